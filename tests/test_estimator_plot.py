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


@pytest.mark.parametrize("name, said", [
    ("nowhere/x.png", "{tmp}/nowhere is not a directory"),
    ("x.xyz", "matplotlib writes no .xyz file (it writes "),
])
def test_a_plot_file_that_cannot_be_written_is_refused_before_the_run(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str],
                                                                     name: str, said: str) -> None:
    # after the whole run: a FileNotFoundError and a ValueError traceback from savefig
    out = tmp_path / name
    assert main(["simulate", "--scenario", "paper-square", "--plot", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # refused before the run: no report
    assert captured.err.startswith(f"ipecd: --plot {out}: {said.format(tmp=tmp_path)}")


def test_a_plot_that_savefig_cannot_write_is_an_error_naming_plot(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "short.yaml").write_text("seed: 2\npath: [{straight: 0.05}]\n")
    out = tmp_path / "taken.png"
    out.mkdir()  # a directory of that name: only savefig finds out
    assert main(["simulate", "--scenario", str(tmp_path / "short.yaml"), "--plot", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err == f"ipecd: --plot {out}: cannot write: Is a directory\n"
    assert "scenario short" in captured.out  # this one only after the run
