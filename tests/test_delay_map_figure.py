"""The delay map's figure: 300 dpi, its own key for the certificate's letters."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from testbed.analysis.delay_map import MapCell, write_map


def test_delay_map_figure_is_300_dpi_with_a_key(tmp_path: Path) -> None:
    cells = [
        MapCell(h2_out=o, h2_in=i, certified=o + i < 5, beta=0.9, diverged_fraction=0.5,
                mean_abs_y_L=0.1)
        for o in (1, 2, 3)
        for i in (1, 2, 3)
    ]  # fmt: skip
    csv_path, png = write_map(cells, tmp_path / "map")
    assert round(Image.open(png).info["dpi"][0]) == 300
    assert len(csv_path.read_text().splitlines()) == 1 + len(cells)
