"""The pure estimation core: numpy and the standard library only; no bus, clock, file or network."""
