"""The dashboard end to end in a real headless browser: Debian's chromium driven by Playwright, against
``posetrellis serve`` in a subprocess on the real PostgreSQL and Redis, with a real Celery worker running
the jobs. Sign in, upload, start a job, watch its progress, see its plot and overlay, download its result;
a failed job's error in words; a benchmark's table; and the job page with the keyboard alone."""

from __future__ import annotations

import json
import re
import secrets
import zipfile
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest

from services.bench.api import served
from services.bench.dashboard import CHROMIUM, synthetic_job
from services.jobs import registry
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import SequenceRecord
from tests.helpers.scenes import write_scene
from tests.services.jobs.conftest import Deployment, redis_pg_deployment

pytestmark = pytest.mark.integration

sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed (pip install -e '.[dev]')")
if not Path(CHROMIUM).exists():
    pytest.skip(f"Debian's chromium is not at {CHROMIUM} (make install installs it as root)", allow_module_level=True)
expect = sync_api.expect

FRAMES = 6
CHEAP = {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}}
JOB_TIMEOUT_MS = 240_000


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory, tiny_library_path: Path) -> Iterator[Deployment]:
    with redis_pg_deployment(tmp_path_factory.mktemp("dashboard")) as dep:
        with transaction(dep.settings.database_url) as s:
            registry.register(s, tiny_library_path, "tiny")
        dep.start_worker()
        yield dep


@pytest.fixture(scope="module")
def base(deployment: Deployment) -> Iterator[str]:
    with served(deployment.settings, log=deployment.log_dir / "serve.log") as url:
        yield url


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM)
        yield b
        b.close()


@pytest.fixture
def page(browser: Any, deployment: Deployment) -> Iterator[Any]:
    """A fresh tab; a script error on it fails the test."""
    context = browser.new_context(viewport={"width": 1280, "height": 1000})
    tab = context.new_page()
    errors: list[str] = []
    tab.on("pageerror", lambda exc: errors.append(str(exc)))
    yield tab
    context.close()
    assert not errors, f"script errors: {errors}\n{deployment.logs()}"


@pytest.fixture
def token(deployment: Deployment) -> str:
    with transaction(deployment.settings.database_url) as s:
        return repo.create_user(s, f"web-{secrets.token_hex(4)}")[1]


@pytest.fixture(scope="module")
def walk_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = write_scene(tmp_path_factory.mktemp("webscene") / "walk", n_frames=FRAMES, seed=5)
    out = folder.parent / "walk.zip"
    with zipfile.ZipFile(out, "w") as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(folder).as_posix())
    return out


def get(base: str, token: str, path: str) -> Any:
    r = httpx.get(base + path, headers={"Authorization": f"Bearer {token}"}, timeout=60)
    assert r.status_code == 200, r.text
    return r.json() if r.headers["content-type"].startswith("application/json") else r.text


def sign_in(page: Any, base: str, token: str) -> None:
    page.goto(base + "/")
    page.get_by_label("API token").fill(token)
    page.get_by_role("button", name="Sign in").click()
    expect(page.get_by_role("heading", name="Your jobs")).to_be_visible()


def upload(page: Any, archive: Path) -> None:
    page.get_by_role("link", name="Sequences").click()
    page.get_by_label("Sequence archive").set_input_files(str(archive))
    page.get_by_role("button", name="Upload").click()


def start_job(page: Any, config: str, library: str | None = None, overrides: Any = None, chunk: int = 3) -> int:
    page.get_by_label("Configuration").select_option(config)
    if library:
        page.get_by_label("Library").select_option(library)
    if overrides is not None:
        page.get_by_label("Overrides").fill(json.dumps(overrides))
    page.get_by_label("Frames per task").fill(str(chunk))
    page.get_by_role("button", name="Start job").click()
    expect(page).to_have_url(re.compile(r"#/jobs/\d+$"))
    return int(page.url.rsplit("/", 1)[1])


WATCH = """() => {
  // every status and detect progress the page shows, in order, from now on
  window.seen = {status: [], detect: []};
  const note = () => {
    const s = document.getElementById('job-status');
    const d = document.getElementById('progress-detect');
    const last = (a) => a[a.length - 1];
    if (s && s.textContent && s.textContent !== last(window.seen.status)) window.seen.status.push(s.textContent);
    if (d && d.value !== last(window.seen.detect)) window.seen.detect.push(d.value);
  };
  new MutationObserver(note).observe(document.body, {subtree: true, childList: true, characterData: true,
                                                     attributes: true});
}"""

OVERLAY_AT = """(frame) => {
  const img = document.getElementById('overlay');
  return img.complete && img.naturalWidth > 0 && img.dataset.frame === String(frame);
}"""


def test_sign_in_upload_run_watch_the_plot_and_download(page, base, token, walk_zip, deployment):
    page.goto(base + "/")
    page.get_by_label("API token").fill("not-a-token")
    page.get_by_role("button", name="Sign in").click()
    expect(page.get_by_role("alert")).to_have_text("Your token was refused: unknown or revoked API token")
    sign_in(page, base, token)
    expect(page.get_by_text("No jobs yet.")).to_be_visible()

    upload(page, walk_zip)
    expect(page.locator("#upload-status")).to_have_text(re.compile(r"Uploaded walk: 3 cameras, 6 frames \(id \d+\)\."))
    expect(page.locator("#sequences")).to_contain_text("walk")
    page.evaluate(WATCH)
    job_id = start_job(page, "single", library="tiny", overrides=CHEAP)
    expect(page.get_by_role("heading", name=f"Job {job_id}", exact=True)).to_be_focused()
    expect(page.locator("#job-status")).to_have_text("Status: succeeded", timeout=JOB_TIMEOUT_MS)
    seen = page.evaluate("window.seen")
    assert seen["status"][0] == "Status: queued" and seen["status"][-1] == "Status: succeeded", seen
    assert seen["detect"] == sorted(seen["detect"]) and seen["detect"][-1] == FRAMES, seen
    expect(page.locator("#progress-trajectory")).to_have_attribute("value", str(FRAMES))

    # the summary beside the plot, as the API has them
    job = get(base, token, f"/v1/jobs/{job_id}")
    frames = get(base, token, f"/v1/jobs/{job_id}/frames")
    s = job["summary"]
    expect(page.locator("#summary dd[data-key=mean_error_cm]")).to_have_text(f"{s['mean_error_cm']:.1f} cm")
    expect(page.locator("#summary dd[data-key=missed]")).to_contain_text(f"{s['missed']} of {s['person_frames_truth']}")
    expect(page.locator("#summary dd[data-key=seconds_per_triplet]")).to_have_text(f"{s['seconds_per_triplet']:.2f} s")
    # one on-line error line per person, through every answer with an error (single: no smoothed answers)
    lines = page.locator("#plot path[data-series=online]")
    expect(lines).to_have_count(len(frames["people"]))
    for k, person in enumerate(frames["people"]):
        points = sum(e is not None for e in person["error_cm"])
        assert points > 0
        expect(lines.nth(k)).to_have_attribute("data-points", str(points))
    expect(page.locator("#plot path[data-series=smoothed]")).to_have_count(0)
    expect(page.locator("#plot")).to_contain_text("no smoothed answers")
    # the 3D joints and the overlay at the first frame, then the next one
    answered = [p for p in frames["people"] if frames["frames"][0] in p["frames"]]
    expect(page.locator("#view3d g.skeleton")).to_have_count(len(answered))
    page.wait_for_function(OVERLAY_AT, arg=0)
    page.get_by_role("button", name="Next frame").click()
    expect(page.get_by_label("Frame index")).to_have_value("1")
    page.wait_for_function(OVERLAY_AT, arg=1)
    words = [
        f"person {p['id']}: error {p['error_cm'][p['frames'].index(1)]:.1f} cm"
        for p in frames["people"]
        if 1 in p["frames"] and p["error_cm"][p["frames"].index(1)] is not None
    ]
    missed = frames["missed"][frames["evaluated"].index(1)]
    words += [f"{missed} true person(s) missed"] if missed else []
    expect(page.locator("#frame-info")).to_have_text(f"Frame 1 (0.05 s): {'; '.join(words) or 'no answer'}")
    page.get_by_label("Camera").select_option("cam1")
    page.wait_for_function("() => document.getElementById('overlay').dataset.camera === 'cam1'")

    # downloads with the token in a header: the result document, TRC and BVH
    with page.expect_download() as info:
        page.get_by_role("button", name="Download JSON").click()
    assert info.value.suggested_filename == f"job-{job_id}.json"
    doc = json.loads(Path(info.value.path()).read_text())
    assert doc == get(base, token, f"/v1/jobs/{job_id}/result")
    assert doc["job"]["id"] == job_id and len(doc["frames"]) == FRAMES
    for fmt, start in (("TRC", "PathFileType"), ("BVH", "HIERARCHY")):
        with page.expect_download() as info:
            page.get_by_role("button", name=f"Download {fmt}").click()
        assert info.value.suggested_filename == f"job-{job_id}.{fmt.lower()}"
        assert Path(info.value.path()).read_text().startswith(start), fmt

    # the jobs page lists it with its summary
    page.get_by_role("link", name="Jobs").click()
    row = page.locator(f"#job-row-{job_id}")
    expect(row.locator(".status")).to_have_text("succeeded")
    expect(row).to_contain_text(f"{s['mean_error_cm']:.1f} cm")


def test_a_failed_job_shows_its_error_in_words(page, base, token, deployment, tmp_path):
    sign_in(page, base, token)
    bad = tmp_path / "notes.txt"
    bad.write_text("not a sequence")
    upload(page, bad)
    expect(page.locator("#upload .problem")).to_have_text(
        "The upload was refused: upload a .zip or .tar.gz of a sequence folder, got 'notes.txt'"
    )
    broken = write_scene(tmp_path / "broken", n_frames=FRAMES, seed=8)
    with zipfile.ZipFile(tmp_path / "broken.zip", "w") as zf:
        for p in sorted(broken.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(broken).as_posix())
    upload(page, tmp_path / "broken.zip")
    expect(page.locator("#upload-status")).to_contain_text("Uploaded broken")
    # storage damaged after the upload was checked: the worker cannot read a frame
    with transaction(deployment.settings.database_url) as s:
        rec = s.query(SequenceRecord).filter(SequenceRecord.name == "broken").order_by(SequenceRecord.id.desc()).first()
        stored = Path(rec.storage_path)
    (stored / "frames" / "cam0" / "000004.png").write_bytes(b"this is not a png")
    job_id = start_job(page, "track-only")
    expect(page.locator("#job-status")).to_have_text("Status: failed", timeout=JOB_TIMEOUT_MS)
    error = get(base, token, f"/v1/jobs/{job_id}")["error"]
    assert "000004.png" in error
    expect(page.locator("#job-error")).to_have_text(f"The job failed: {error}")
    expect(page.get_by_role("button", name="Download JSON")).to_be_disabled()
    page.get_by_role("link", name="Jobs").click()
    expect(page.locator(f"#job-row-{job_id}")).to_contain_text(error)


def test_a_benchmark_shows_its_table(page, base, token, walk_zip):
    sign_in(page, base, token)
    upload(page, walk_zip)
    expect(page.locator("#upload-status")).to_contain_text("Uploaded walk")
    page.get_by_role("link", name="Benchmarks").click()
    expect(page.get_by_text("No benchmarks yet.")).to_be_visible()
    page.get_by_label("Name").fill("web bench")
    page.get_by_label(re.compile(r"^walk \(id \d+\)$")).check()
    page.get_by_label("track-only").check()
    page.get_by_role("button", name="Start benchmark").click()
    expect(page).to_have_url(re.compile(r"#/benchmarks/\d+$"))
    bench_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#bench-status")).to_have_text(
        "1 of 1 jobs succeeded, 0 failed, 0 queued or running", timeout=JOB_TIMEOUT_MS
    )
    table = get(base, token, f"/v1/benchmarks/{bench_id}")["table"]
    rows = page.locator("#table1-rows tbody tr")
    expect(rows).to_have_count(len(table))
    assert [r["sequence"] for r in table] == ["walk", "all"]
    cells = rows.nth(0).locator("td")
    for k, text in enumerate(("track-only", "walk", "done")):
        expect(cells.nth(k)).to_have_text(text)
    expect(rows.nth(1)).to_have_class("pooled")
    page.get_by_role("link", name="Benchmarks").click()
    expect(page.locator("#benchmarks")).to_contain_text("web bench")


def tab_to(page: Any, selector: str, limit: int = 60) -> None:
    """Press Tab until the element matching ``selector`` has the focus."""
    for _ in range(limit):
        page.keyboard.press("Tab")
        if page.evaluate("(sel) => document.activeElement && document.activeElement.matches(sel)", selector):
            return
    raise AssertionError(f"{selector} never got the focus in {limit} presses of Tab")


def test_the_job_page_works_with_the_keyboard_alone(page, base, token, deployment):
    with transaction(deployment.settings.database_url) as s:
        user = repo.user_for_token(s, token)
        job_id = synthetic_job(s, deployment.settings, user.id, 60)
    page.goto(base + "/")
    expect(page.get_by_label("API token")).to_be_focused()
    page.keyboard.type(token)
    page.keyboard.press("Enter")
    expect(page.get_by_role("heading", name="Your jobs")).to_be_focused()
    tab_to(page, f"a[href='#/jobs/{job_id}']")
    page.keyboard.press("Enter")
    expect(page.get_by_role("heading", name=f"Job {job_id}", exact=True)).to_be_focused()
    expect(page.locator("#job-status")).to_have_text("Status: succeeded")
    page.wait_for_function(OVERLAY_AT, arg=0)

    # in the page's order: the per-frame table, the downloads, the frame, the 3D view
    tab_to(page, "#plot-table summary")
    page.keyboard.press("Enter")
    expect(page.locator("#plot-table tbody tr")).to_have_count(60)
    tab_to(page, "#download-json")
    with page.expect_download() as info:
        page.keyboard.press("Enter")
    assert json.loads(Path(info.value.path()).read_text())["job"]["id"] == job_id
    tab_to(page, "#frame")
    page.keyboard.press("Control+A")
    page.keyboard.type("48")
    page.keyboard.press("Enter")
    page.wait_for_function(OVERLAY_AT, arg=48)
    tab_to(page, "#frame-next")
    page.keyboard.press("Enter")
    expect(page.locator("#frame-info")).to_have_text("Frame 49 (2.45 s): 1 true person(s) missed")
    page.wait_for_function(OVERLAY_AT, arg=49)
    title = page.locator("#view3d-title")
    before = title.text_content()
    tab_to(page, "#turn-right")
    page.keyboard.press("Enter")
    expect(title).not_to_have_text(before or "")
    expect(title).to_have_text("3D joints at frame 49, seen from 315° around and 20° above")
    tab_to(page, "#view3d")
    page.keyboard.press("ArrowUp")
    expect(title).to_have_text("3D joints at frame 49, seen from 315° around and 30° above")


def test_bench_dashboard_prints_the_page_load_times(deployment, tmp_path, capsys):
    from services.bench.dashboard import bench_dashboard
    from services.cli.report import emit

    # in a thread of its own: the tests' browser holds Playwright's sync API in this one
    with ThreadPoolExecutor(1) as pool:
        report = pool.submit(bench_dashboard, deployment.settings, frames=20, loads=2).result()
    assert emit(report, str(tmp_path / "dash.json")) == 0
    out = capsys.readouterr().out
    assert "dashboard job page, 20-frame job" in out and "first overlay image shown" in out
    doc = json.loads((tmp_path / "dash.json").read_text())
    assert len(doc["job_ready_ms"]) == len(doc["overlay_ready_ms"]) == 2
    assert all(0 < a <= b for a, b in zip(doc["job_ready_ms"], doc["overlay_ready_ms"], strict=True))
    assert 0 < doc["frames_bytes"] < doc["result_bytes"]
    with pytest.raises(ValueError, match="frames and loads must be at least 2"):
        bench_dashboard(deployment.settings, frames=1)
