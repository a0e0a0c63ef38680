"""atmo-deploy review and fly --review/--video on one real flight against the emulator."""

from __future__ import annotations

import base64
import re
import subprocess

import pytest
from review_helpers import POLICY, REPO, tool, write_hover_log

from atmo_deploy.review.flight import load_flight
from atmo_deploy.review.metadata import file_hash

SECTIONS = ("header", "timelines", "timeline-position", "timeline-attitude", "timeline-tilt",
            "timeline-motors", "timeline-timing", "timeline-events", "sysid", "video")


def _review(*args: str, cwd=REPO) -> subprocess.CompletedProcess:
    return subprocess.run([tool("atmo-deploy"), "review", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=180, check=False)


def test_fly_writes_a_self_contained_review_with_every_section(demo_flight):
    out = demo_flight["stdout"].read_text()
    assert f"review page: {demo_flight['review']}" in out
    assert f"video: {demo_flight['video']}" in out
    page = demo_flight["review"].read_text(encoding="utf-8")
    for section in SECTIONS:
        assert f'id="{section}"' in page, section
    # opens from disk: no external script, style sheet, image or video
    assert not re.search(r'<(script|link|img|video)[^>]+(src|href)="(https?:)?//', page)
    assert "Bokeh" in page and page.count('class="bk-root"') + page.count("data-root-id") >= 6
    header = page[page.index('id="header"'):page.index('id="timelines"')]
    report = load_flight(demo_flight["log"]).report
    if report["success"]:
        assert "SUCCESS" in header and "<th>failsafe</th><td>none</td>" in header
        for phase in ("take-off", "hand-over", "offboard", "touchdown", "disarm"):
            assert f"{phase} " in page
    else:
        assert "NO SUCCESSFUL LANDING" in header and report["failsafe"] in header
    assert file_hash(POLICY) in header and "udpin://127.0.0.1:" in header
    assert "atmo (5.488 kg)" in header and "0.1.0" in header
    sysid = page[page.index('id="sysid"'):page.index('id="video"')]
    assert "<td>T_m</td>" in sysid and "<td>latency</td>" in sysid
    assert sysid.count("data:image/png;base64,") >= 2
    assert "Replayed from the emulator's ground truth." in page
    assert "z (up) truth" in page and "z (up) estimate" in page  # --hil-log overlaid
    video = re.search(r'src="data:video/mp4;base64,([^"]+)"', page)
    assert video and base64.b64decode(video.group(1)) == demo_flight["video"].read_bytes()


def test_the_log_carries_its_report_and_metadata(demo_flight):
    flight = load_flight(demo_flight["log"])
    assert flight.report_from_log and isinstance(flight.report["success"], bool)
    assert flight.metadata["controller"] == "rl"
    assert flight.metadata["controller_hash"] == file_hash(POLICY)
    assert flight.metadata["goal_xy_enu"] == [0.0, 0.0]
    labels = [label for _, label in flight.phases]
    assert labels[0] == "take-off"
    if flight.report["success"]:
        assert labels[:5] == ["take-off", "hand-over", "offboard", "touchdown", "disarm"]
        assert 55.0 < flight.report["touchdown_tilt_deg"] < 80.0
    else:
        assert "failsafe" in labels


def test_two_logs_give_a_comparison(demo_flight, tmp_path):
    page = tmp_path / "compare.html"
    result = _review(str(demo_flight["log"]), str(demo_flight["truth"]), "-o", str(page))
    assert result.returncode == 0, result.stderr
    text = page.read_text()
    assert 'id="comparison"' in text and "Flight comparison: 2 flights" in text
    assert "flight</td>" in text and "truth</td>" in text


def test_a_truth_log_reviews_without_a_runtime_report(tmp_path):
    log = write_hover_log(tmp_path / "hover.mcap", [(1.0, 0.0), (2.0, 40.0)])
    result = _review(str(log), "-o", str(tmp_path / "hover.html"), "--no-sysid")
    assert result.returncode == 0, result.stderr
    text = (tmp_path / "hover.html").read_text()
    assert "no landing report in this log" in text and 'id="sysid"' not in text


@pytest.mark.parametrize("make_input, extra, message", [
    (lambda d: d / "missing.mcap", [], "does not exist"),
    (lambda d: (d / "bad.mcap").write_bytes(b"\x89MCAP0\r\ngarbage") and d / "bad.mcap", [],
     "corrupt"),
    (lambda d: (d / "text.mcap").write_text("hello") and d / "text.mcap", [], "not an MCAP"),
    (lambda d: write_hover_log(d / "ok.mcap", [(0.5, 0.0)]), ["-o", "page.txt"], ".html"),
    (lambda d: write_hover_log(d / "ok.mcap", [(0.5, 0.0)]), ["--video", "none.mp4"],
     "no such file"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, make_input, extra, message):
    path = make_input(tmp_path)
    args = [str(path), *extra]
    if "-o" not in extra:
        args += ["-o", "page.html"]
    result = _review(*args, cwd=tmp_path)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.htm*")) and not list(tmp_path.glob("*.txt"))


@pytest.mark.realtime  # its own flight; the demo-flight tests share one (tests/conftest.py)
def test_a_dds_flight_reviews_with_the_same_code(tmp_path):
    """fly --link dds against atmo-hil serve --dds: the same page from the DDS link's log."""
    pytest.importorskip("cyclonedds")
    log, truth, page = tmp_path / "dds.mcap", tmp_path / "truth.mcap", tmp_path / "dds.html"
    result = subprocess.run(
        [tool("atmo-deploy"), "fly", "--sim", "--link", "dds", "--speed", "1",
         "--stale-limit-ms", "1000", "--policy", str(POLICY), "--log", str(log),
         "--hil-log", str(truth), "--review", str(page)],
        cwd=REPO, capture_output=True, text=True, timeout=240, check=False)
    assert result.returncode in (0, 1) and page.is_file(), result.stdout[-3000:]
    flight = load_flight(log, truth)
    assert flight.metadata["link"].startswith("dds (domain ")
    assert flight.report_from_log and flight.truth is not None
    assert flight.motor_commands is not None and flight.esc_rpm is not None
    text = page.read_text()
    for section in SECTIONS:
        assert f'id="{section}"' in text, section
    assert "dds (domain" in text and "z (up) truth" in text


@pytest.mark.parametrize("args, message", [
    (["--video", "f.avi"], ".mp4"),
    (["--video", "f.mp4", "--video-size", "100x7"], "multiples of 8"),
    (["--review", "page.txt"], ".html"),
    (["--foxglove", "70000"], "outside [0, 65535]"),
])
def test_bad_fly_review_options_are_refused_before_flying(tmp_path, args, message):
    result = subprocess.run([tool("atmo-deploy"), "fly", "--policy", str(POLICY),
                             "--connect", "udpin://127.0.0.1:9", "--log",
                             str(tmp_path / "f.mcap"), *args], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not list(tmp_path.glob("*.mp4"))
    assert not (tmp_path / "f.mcap").exists()  # refused before the flight log was opened
