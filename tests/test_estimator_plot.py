"""`ipecd simulate --plot`: the paths are drawn to a real PNG file (matplotlib is a test extra)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ipecd.cli import main

pytest.importorskip("matplotlib", reason="matplotlib is in the test extras: pip install '.[test]'")


def test_simulate_plot_writes_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "square.png"
    assert main(["simulate", "--scenario", "paper-square", "--plot", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000  # axes, four paths and a legend, not an empty canvas
    captured = capsys.readouterr()
    assert f"plot written to {out}" in captured.out + captured.err
