"""report.html: the summary table a person reads, and with truth the composite's panels (ours,
truth, error heat map), its error over time and the error budget; parsed back from the HTML."""

import base64
import html.parser

import cv2
import numpy as np
import pytest

from ar_relight.core.errors import ParameterError, ShapeError
from ar_relight.pipeline.replay import ReplayResult, write_outputs
from ar_relight.sinks import write_report
from ar_relight.sinks.report import HEAT_MAP, MISSING_RGB

STAGES = ("detect", "render")
H, W = 24, 32  # a small crop


class Page(html.parser.HTMLParser):
    """Tables (rows of cell texts), images (alt -> decoded PNG bytes) and the text."""

    def __init__(self, text):
        super().__init__()
        self.tables, self.images, self.text, self._cell = [], {}, [], None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "img":
            head, data = a["src"].split(",", 1)
            assert head == "data:image/png;base64"  # self-contained: nothing fetched
            assert a["alt"] not in self.images
            self.images[a["alt"]] = base64.b64decode(data)

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)

    def table(self, first_header):
        """The table whose first row starts with ``first_header``, as {first cell: rest}."""
        for t in self.tables:
            if t and t[0][0] == first_header:
                return {r[0]: r[1:] for r in t}
        raise AssertionError(f"no table starting {first_header!r}")


def _rgb(png):
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)


def _inputs(n=12):
    rows = [{"frame": i, "timings_ms": {"detect": 2.0, "render": 3.0}} for i in range(n)]
    lighting = [{"sequence": "seq_000", "method": "paper", "reason": "first",
                 "versions": [{"version": 1, "fidelity": "full"}], "full_version": 1,
                 "timings_ms": {"capture_ms": 50.0, "full_lighting_ms": 20.0},
                 "first_frame": 0, "latency_ms": 80.0, "full_first_frame": 0,
                 "full_latency_ms": 80.0},
                {"sequence": "seq_001", "method": "paper", "reason": "light changed",
                 "versions": [{"version": 2, "fidelity": "coarse"},
                              {"version": 3, "fidelity": "full"}], "full_version": 3,
                 "timings_ms": {"capture_ms": 50.0, "coarse_lighting_ms": 5.0},
                 "first_frame": 6, "latency_ms": 120.0, "full_first_frame": 8,
                 "full_latency_ms": 180.0}]
    return rows, lighting


def _panel(frame, rng):
    err = rng.uniform(-0.05, 0.05, (H, W)).astype(np.float32)
    err[0, 0], err[0, 1], err[0, 2], err[0, 3], err[0, 4] = 0.10, 0.5, -0.10, 0.0, np.nan
    ratio = np.ones((H, W), np.float32)
    ratio[:, :8] = 0.0
    serr = np.full((H, W), np.nan, np.float32)
    serr[:, :8] = -0.02
    return {"frame": frame, "ours": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            "truth": rng.integers(0, 256, (H, W, 3), dtype=np.uint8), "object_error": err,
            "shadow_ours": ratio, "shadow_truth": np.clip(ratio + 0.01, 0, 1),
            "shadow_error": serr}


def _truth(frames=(3, 9)):
    rng = np.random.default_rng(0)
    return {
        "summary": {"frames": 12, "object_mean_rel": 0.0231,
                    "object_mean_rel_rgb": [0.012, -0.004, None], "object_rel_rms": 0.045,
                    "shadow_rel_rms": 0.12, "psnr_db": 31.24, "truth_noise_object": 0.03,
                    "truth_noise_shadow": None, "interior_ssim": 0.95891},
        "frames": [{"frame": i, "timestamp_s": i / 30, "object_mean_rel": 0.02 + 0.001 * i,
                    "object_rel_rms": 0.04, "shadow_rel_rms": None if i == 5 else 0.1,
                    "psnr_db": 30.0 + 0.1 * i} for i in range(0, 12, 2)],
        "panels": [_panel(f, rng) for f in frames],
        "budget": [{"swap": "ours (nothing swapped)", "object_mean_rel": 0.0231,
                    "object_rel_rms": 0.045, "shadow_rel_rms": 0.12, "psnr_db": 31.24},
                   {"swap": "true lighting", "object_mean_rel": -0.004,
                    "object_rel_rms": float("nan"), "shadow_rel_rms": 0.05, "psnr_db": None},
                   {"swap": "all swapped", "object_mean_rel": 0.0, "object_rel_rms": 0.031,
                    "shadow_rel_rms": 0.03, "psnr_db": 36.0}]}


@pytest.fixture(scope="module")
def with_truth(tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "report.html"
    rows, lighting = _inputs()
    pose = {"frame": [0, 1, 2], "rotation_deg": [0.1, 0.2, 0.3],
            "translation_m": [0.001, 0.002, 0.003]}
    write_report(path, "a replay", [("frames", 12), ("frame rate (frames/s)", 29.97123),
                                    ("set-up time (s)", float("nan")), ("method", "paper"),
                                    ("unknown", None), ("shadow on the table", True)],
                 rows, STAGES, lighting, pose, _truth())
    return path, Page(path.read_text())


def test_panels_for_each_truth_frame(with_truth):
    _, page = with_truth
    panels = [a for a in page.images if a.startswith("frame ")]
    # Per frame: ours, truth, object error; shadow ratio ours, truth, error.
    assert len(panels) == 2 * 6
    for f in (3, 9):
        for what in ("ours", "truth", "object error", "shadow ratio, ours",
                     "shadow ratio, truth", "shadow ratio error"):
            img = _rgb(page.images[f"frame {f}: {what}"])
            assert img.shape == (H, W, 3)  # the crop as given, not scaled
    # ours and truth are the arrays themselves (PNG is lossless), RGB order kept.
    truth = _truth()
    assert np.array_equal(_rgb(page.images["frame 9: ours"]), truth["panels"][1]["ours"])
    assert np.array_equal(_rgb(page.images["frame 3: truth"]), truth["panels"][0]["truth"])
    # The plots: error over time, frame time, lighting latency, pose error.
    assert {"Error over time", "Frame time", "Lighting-change latency", "Pose error"} <= \
        set(page.images)
    assert "±10 %" in "".join(page.text)  # the colour bar's range is stated


def test_heat_map_colours(with_truth):
    import matplotlib

    _, page = with_truth
    err = _rgb(page.images["frame 3: object error"])
    top = np.round(np.array(matplotlib.colormaps[HEAT_MAP](1.0)[:3]) * 255)
    bottom = np.round(np.array(matplotlib.colormaps[HEAT_MAP](0.0)[:3]) * 255)
    # +10 % is the map's saturated positive end (red), and so is +50 % (clipped); -10 %
    # the negative end (blue); 0 near white; NaN neutral grey. Exact: PNG is lossless and
    # the colours come from the map's 256-entry table, whose ends are the map's ends.
    assert np.array_equal(err[0, 0], top) and np.array_equal(err[0, 1], top)
    assert err[0, 0, 0] > 2 * err[0, 0, 2]
    assert np.array_equal(err[0, 2], bottom) and err[0, 2, 2] > 2 * err[0, 2, 0]
    assert err[0, 3].min() > 200 and np.ptp(err[0, 3].astype(int)) < 10
    assert tuple(err[0, 4]) == MISSING_RGB
    # The shadow: ratio 0 black, 1 white; its error NaN off the shadow, grey there.
    ratio = _rgb(page.images["frame 3: shadow ratio, ours"])
    assert (ratio[:, :8] == 0).all() and (ratio[:, 8:] == 255).all()
    serr = _rgb(page.images["frame 3: shadow ratio error"])
    assert (serr[:, 8:] == MISSING_RGB).all()
    assert serr[0, 0, 2] > serr[0, 0, 0]  # -2 %: on the blue side


def test_budget_and_truth_summary_formatted(with_truth):
    _, page = with_truth
    budget = page.table("swapped for the truth")
    # Fractions as percent (2 decimals; the mean signed), PSNR in dB; NaN and None a dash.
    assert budget["ours (nothing swapped)"] == ["+2.31", "4.50", "12.00", "31.2"]
    assert budget["true lighting"] == ["-0.40", "–", "5.00", "–"]
    assert budget["all swapped"] == ["+0.00", "3.10", "3.00", "36.0"]
    assert list(budget)[1:] == ["ours (nothing swapped)", "true lighting", "all swapped"]
    summary = page.table("truth frames compared")
    assert summary["truth frames compared"] == ["12"]
    assert summary["object rel. RMS error (%)"] == ["4.50"]
    assert summary["PSNR (dB)"] == ["31.2"]
    assert summary["truth noise, shadow (%, rel. per pixel)"] == ["–"]
    # the detail kept, a ratio as itself; a figure the evaluation did not give is left out
    assert summary["detail kept: SSIM over the interior"] == ["0.959"]
    assert "detail kept: gradient energy / the truth's, interior" not in summary
    # per channel, signed, a channel without a figure a dash
    assert summary["object mean error per channel, R / G / B (%)"] == ["+1.20 / -0.40 / –"]


def test_summary_cells_hold_one_value(with_truth):
    path, page = with_truth
    top = page.tables[0]
    assert dict(map(tuple, top)) == {
        "frames": "12", "frame rate (frames/s)": "29.97", "set-up time (s)": "–",
        "method": "paper", "unknown": "–", "shadow on the table": "yes"}
    for t in page.tables:
        for r in t:
            for c in r:
                assert c and not c.startswith(("[", "{", "(")) and "nan" not in c.lower()
    assert "No truth" not in path.read_text()


def test_a_list_in_a_cell_is_refused(tmp_path):
    rows, lighting = _inputs()
    with pytest.raises(ParameterError, match=r"summary.*pose.*list"):
        write_report(tmp_path / "r.html", "t", [("pose", [0.1, 0.2])], rows, STAGES,
                     lighting)
    truth = _truth()
    truth["budget"][1]["psnr_db"] = [30.0]
    with pytest.raises(ParameterError, match=r"budget.*psnr_db"):
        write_report(tmp_path / "r.html", "t", [], rows, STAGES, lighting, truth=truth)
    truth = _truth()
    truth["panels"][0]["object_error"] = np.zeros((H, W + 1), np.float32)
    with pytest.raises(ShapeError, match=r"object_error.*\(24, 33\)"):
        write_report(tmp_path / "r.html", "t", [], rows, STAGES, lighting, truth=truth)
    assert not (tmp_path / "r.html").exists()  # nothing half written


def test_without_truth_the_report_says_so(tmp_path):
    rows, lighting = _inputs()
    write_report(tmp_path / "r.html", "t", [("frames", 12)], rows, STAGES, lighting)
    text = (tmp_path / "r.html").read_text()
    page = Page(text)
    assert "No truth: the recording has none" in text and "no composite error" in text
    assert not [a for a in page.images if a.startswith("frame ")]
    assert "Error budget" not in text and "Error over time" not in page.images
    assert "<td>built</td>" in text  # the lighting table stays


def test_truth_without_budget_or_shadow(tmp_path):
    rows, lighting = _inputs()
    truth = _truth(frames=(4,))
    truth["budget"] = None
    for k in ("shadow_ours", "shadow_truth", "shadow_error"):
        truth["panels"][0][k] = None
    write_report(tmp_path / "r.html", "t", [], rows, STAGES, lighting, truth=truth)
    page = Page((tmp_path / "r.html").read_text())
    assert sorted(a for a in page.images if a.startswith("frame ")) == [
        "frame 4: object error", "frame 4: ours", "frame 4: truth"]
    assert "No error budget was computed." in "".join(page.text)


def test_report_stays_small(with_truth):
    path, _ = with_truth
    # Four plots at 90 dpi (~800 px wide, flat colours: 15-35 kB each as PNG) and twelve
    # 24x32 panels (noise: ~2.4 kB each, flat shadow ones 0.1 kB), base64 adds a third:
    # ~140 kB measured; 250 kB allows for other fonts and matplotlib versions.
    assert path.stat().st_size < 250_000, path.stat().st_size


def test_write_outputs_summary_is_readable(tmp_path):
    rows, lighting = _inputs(170)
    rng = np.random.default_rng(1)
    rot, trans = rng.gamma(2.0, 0.1, 300), rng.gamma(2.0, 0.0005, 300)
    summary = {"frames": 170, "frames_written": 170, "wall_s": 12.3456, "fps": float("nan"),
               "setup_s": 2.0, "method": "paper", "decode_failed": 0, "behind_camera": 0,
               "no_lighting": 0, "tracked": 150, "held": 15, "lost": 5, "shadow": True,
               "table_albedo": (0.41, 0.38, 0.351), "per_frame": list(range(170)),
               "pose_errors": {"frame": list(range(300)), "rotation_deg": rot.tolist(),
                               "translation_m": trans.tolist()}}
    write_outputs(ReplayResult(rows, lighting, summary), tmp_path, "a replay", _truth())
    text = (tmp_path / "report.html").read_text()
    page = Page(text)
    top = {r[0]: r[1] for r in page.tables[0]}
    assert top["wall time (s)"] == "12.35" and top["frame rate (frames/s)"] == "–"
    assert top["frames tracked (%)"] == "88.2 (150 frames)"
    assert top["frames lost: object hidden (%)"] == "2.9 (5 frames)"
    assert top["table albedo"] == "0.41, 0.38, 0.351"
    assert top["frames with a pose against truth"] == "300"
    assert top["rotation error: median / p95 (deg)"] == \
        f"{np.median(rot):.3f} / {np.percentile(rot, 95):.3f}"
    assert top["translation error: median / p95 (mm)"] == \
        f"{np.median(trans) * 1e3:.2f} / {np.percentile(trans, 95) * 1e3:.2f}"
    assert "per frame" not in top and "pose_errors" not in text  # a list is no cell
    assert max(len(c) for c in top.values()) < 30
    assert len([a for a in page.images if a.startswith("frame ")]) == 12  # truth passed on
    assert top["set-up time (s)"] == "2" and top["shadow on the table"] == "yes"
