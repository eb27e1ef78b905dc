"""ipecd: Internal Position Error Correction (Borenstein, IROS '94) on a Smart Encoder Trailer, over CAN."""

__version__ = "0.1.0"
