"""Figures, thumbnails and HTML fragments of the report (pure functions)."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
from matplotlib.image import imread

from phenofuse.report import figures as F
from phenofuse.report import html as H


def _series(dates, treatments=("N0", "N1"), organs=("image",), trait="plant_ratio"):
    rows = []
    for o in organs:
        for k, tr in enumerate(treatments):
            for j, d in enumerate(dates):
                m = 0.3 + 0.1 * k + 0.05 * j
                rows.append((trait, o, "fraction", tr, pd.Timestamp(d), m, m - 0.02, m + 0.03, 4))
    return pd.DataFrame(
        rows, columns=["trait", "organ", "unit", "treatment", "date", "median", "q25", "q75", "n"]
    )


def _png_shape(data: bytes) -> tuple[int, ...]:
    return imread(io.BytesIO(data), format="png").shape


def test_treatment_figure_single_date_and_absent_trait():
    s = _series(["2021-05-04"])
    tf = F.treatment_figure(s, "plant_ratio")
    assert tf is not None and tf.organs == ["image"]
    ax = tf.figure.axes[0]
    # one point per treatment, dodged sideways around the single date (< 0.8 day apart)
    xs = [float(c.lines[0].get_xdata()[0]) for c in ax.containers]
    assert len(xs) == 2 and 0 < abs(xs[1] - xs[0]) <= 0.8
    lo, hi = ax.get_xlim()
    assert lo < min(xs) and max(xs) < hi  # nothing drawn outside the axes
    png = F.png_bytes(tf.figure)
    h, w, _ = _png_shape(png)
    assert w >= 500 and h >= 300
    assert "2 treatments" in tf.alt and "1 dates" in tf.alt and "N1 0.400" in tf.alt
    assert F.treatment_figure(s, "ear_density") is None
    assert F.treatment_figure(s.iloc[:0], "plant_ratio") is None


def test_treatment_figure_error_bars_are_the_iqr_and_one_panel_per_organ():
    s = _series(["2021-05-04", "2021-05-18", "2021-06-01"], organs=("plant", "leaves", "ears"))
    tf = F.treatment_figure(s, "plant_ratio")
    assert [a.get_title() for a in tf.figure.axes if a.get_visible()][:3] == [
        "plant",
        "leaves",
        "ears",
    ]
    ax = tf.figure.axes[0]
    # errorbar containers: (data line, caps, bar LineCollection); segments span q25..q75
    container = ax.containers[0]
    segs = container.lines[2][0].get_segments()
    spans = sorted(round(float(seg[1][1] - seg[0][1]), 6) for seg in segs)
    assert spans == [0.05, 0.05, 0.05]  # q75 - q25 = 0.03 + 0.02
    line = container.lines[0]
    assert np.allclose(line.get_ydata(), [0.3, 0.35, 0.4])


def test_thumbnail_colouring():
    labels = np.array([[0, 1], [2, 7]], np.uint8)
    rgb = F.label_image(labels)
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 2, 3)
    assert tuple(rgb[0, 0]) == F.LABEL_COLOURS[0] and tuple(rgb[0, 1]) == F.LABEL_COLOURS[1]
    assert tuple(rgb[1, 0]) == F.LABEL_COLOURS[2] and tuple(rgb[1, 1]) == F.LABEL_OTHER
    brf = np.array([[0.0, 0.25], [0.5, np.nan]], np.float32)
    g = F.scalar_image(brf, 0.0, 0.5, "gray")
    assert tuple(g[0, 0]) == (0, 0, 0) and tuple(g[1, 0]) == (255, 255, 255)
    assert abs(int(g[0, 1, 0]) - 128) <= 1 and tuple(g[1, 1]) == F.NAN_COLOUR
    col = np.zeros((4, 4, 3), np.float32)
    col[..., 1] = 1000.0
    col[0, 0] = np.nan
    c = F.rgb_image(col)
    assert c[1, 1, 1] == 255 and c[1, 1, 0] == 0 and tuple(c[0, 0]) == F.NAN_COLOUR
    big = np.zeros((300, 1000, 3), np.uint8)
    assert F.shrink(big, 200).shape == (60, 200, 3)
    assert _png_shape(F.png_bytes(F.label_image(np.zeros((6, 9), np.uint8))))[:2] == (6, 9)
    assert F.robust_range([np.full((2, 2), np.nan)]) == (0.0, 1.0)


def test_format_and_units():
    assert F.format_value(0.39201) == "0.392"
    assert F.format_value(1234.5) == "1234"  # 3 significant digits but never fewer integers
    assert F.format_value(float("nan")) == "–"
    assert F.format_value(8.9e-5) == "8.90e-05"
    assert F.unit_label("1") == "dimensionless" and F.unit_label("m") == "m"


def test_html_escapes_data_and_orders_sections():
    summary = pd.DataFrame(
        [("error", "unreadable:<x>", "brf", 1, "C1", "<script>alert(1)</script>")],
        columns=["severity", "reason", "step", "n_captures", "example_capture", "example_message"],
    )
    problems = pd.DataFrame(
        [("C1", "P1", "2021-05-04 13:20", "partial", "unreadable:<x>", "")],
        columns=["capture_id", "plot_id", "time", "status", "errors", "warnings"],
    )
    frag = H.render_qc(summary, problems)
    assert "<script>" not in frag and "&lt;script&gt;alert(1)&lt;/script&gt;" in frag
    assert "unreadable:&lt;x&gt;" in frag
    header = H.Header(
        campaign="trial <21F>",
        description="",
        run_id="r1",
        date="2021-05-04",
        version="0.1.0",
        run_version="0.1.0",
        duration="1.0 s",
        executor="local:2",
        run_status="finished",
        counts={"ok": 3, "partial": 1, "failed": 0},
        n_rejected=0,
        links={"traits.csv": "../traits.csv", "run.log": None},
    )
    page = H.render_page(
        "trial <21F> — phenofuse report",
        [H.render_header(header), frag, H.render_traits(pd.DataFrame())],
    )
    assert page.startswith("<!DOCTYPE html>") and "<title>trial &lt;21F&gt;" in page
    assert '<a href="../traits.csv">' in page and "run.log (not written)" in page
    assert page.index('id="qc"') < page.index('id="traits"')
    assert "http://" not in page and "https://" not in page  # nothing fetched from outside
