"""``ffarm report``: the static site of a scoring run, its data, and the pages in a real browser
(headless Chromium through Playwright; skipped with the reason where either is missing)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ffarm import cli
from ffarm.report import ReportError, build_report, replay_task
from ffarm.report.data import Results, styles
from ffarm.scoring.plots import PLOTS, error_band

pytest.importorskip("jinja2")
pytest.importorskip("matplotlib")
pytestmark = pytest.mark.xdist_group("report")  # one scoring run shared by the module's tests

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
POLICIES = ("dsc", "zero", "dsc-observer")
SCENARIOS = ("paper", "uncertain", "no-velocity")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A small scoring run (3 policies, 3 scenarios, 2 seeds of 1 s), its leaderboard.json and report."""
    out = tmp_path_factory.mktemp("scored")
    args = [
        "score",
        "--policies",
        ",".join(POLICIES),
        "--scenarios",
        ",".join(SCENARIOS),
        "--seeds",
        "0-1",
        "--duration",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
        "--workers",
        "1",
    ]
    assert cli.main([*args, "--no-report"]) == 0  # writes leaderboard.json
    build_report(out, workers=2)  # the replays rerun in two worker processes
    return out


def test_a_missing_leaderboard_json_is_one_clear_error(tmp_path, site, capsys):
    shutil.copy(site / "results.json", tmp_path / "results.json")
    with pytest.raises(ReportError, match=r"leaderboard.json not found"):
        build_report(tmp_path)
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "leaderboard.json not found" in capsys.readouterr().err
    (tmp_path / "leaderboard.json").write_text('{"tracks": {"state": {"scenarios": "paper"}}}')
    with pytest.raises(ReportError, match=r"track 'state' has no list 'scenarios'"):
        build_report(tmp_path)


def test_a_malformed_results_json_is_one_clear_error_naming_the_field(tmp_path, site):
    for name in ("results.json", "leaderboard.json"):
        shutil.copy(site / name, tmp_path / name)
    results = json.loads((tmp_path / "results.json").read_text())
    results["aggregates"][0]["rank"] = "1"
    (tmp_path / "results.json").write_text(json.dumps(results))
    with pytest.raises(ReportError, match=r"results\.json, aggregate 0: field 'rank' must be int, got '1'"):
        build_report(tmp_path)


def test_styles_stay_distinct_for_many_policies():
    names = [f"p{i}" for i in range(40)]
    palette = styles(names)
    assert len({palette[n].colour for n in names[:20]}) == 20  # 20 policies: 20 colours
    assert len({(s.colour, s.marker) for s in palette.values()}) == 40  # beyond: the marker tells them apart
    assert styles(names[:5]) == {n: palette[n] for n in names[:5]}  # a policy keeps its style as others are added


def test_every_page_and_plot_is_written_and_every_link_resolves(site):
    report = site / "report"
    pages = {p.name for p in report.glob("*.html")}
    assert pages == {"index.html", *(f"scenario-{s}.html" for s in SCENARIOS), *(f"policy-{p}.html" for p in POLICIES)}
    for page in pages:
        html = (report / page).read_text()
        for link in re.findall(r'(?:href|src)="([^"#]+)"', html):
            assert "://" not in link, f"{page} loads {link} from the network"
            assert (report / link).is_file(), f"{page} links to a missing {link}"
    index = (report / "index.html").read_text()
    board = json.loads((site / "leaderboard.json").read_text())
    for track, info in board["tracks"].items():
        assert f'id="track-{track}"' in index
        assert all(f'href="policy-{row["policy"]}.html"' in index for row in info["ranking"])
    for svg in report.glob("plots/*.svg"):
        assert svg.read_text().lstrip().startswith("<?xml") and "<path" in svg.read_text()
    ranked = (report / "plots" / "scenario-uncertain-pareto.svg").read_text()
    assert "budget: 2 x dsc" in ranked  # the track's energy budget is drawn on a ranked scenario


def test_a_replay_reruns_the_stored_episode(site):
    data = Results.load(site)
    assert data.chosen_seeds("dsc", "paper") == {"median": 0}  # a deterministic scenario: both seeds the same episode
    for policy in ("dsc", "dsc-observer"):
        for seed in data.chosen_seeds(policy, "uncertain").values():
            path = site / "report" / "replays" / f"{policy}__uncertain__{seed}.json"
            replay = json.loads(path.read_text())["replay"]
            assert replay["matches"] is True  # the rerun's end-effector path is the stored one
            stored = data.series(policy, "uncertain", seed)
            joints = np.array(replay["joints"])  # 1 s at 100 Hz: every sample is both stored and drawn
            assert joints.shape == (len(stored["ee_pos"]), 3, 2) and len(replay["voltage"]) == len(replay["t"]) - 1
            # the drawn end-effector (from the rerun's joint angles) is at the stored end-effector positions
            assert np.allclose(joints[:, 2], stored["ee_pos"], atol=1e-5)
            # rerun here alone: the worker's batched replay, exactly
            assert replay_task(data, policy, "uncertain", seed).run() == replay


def test_a_policy_that_cannot_be_rebuilt_loses_its_replays_only(site, tmp_path):
    copy = tmp_path / "scored"
    shutil.copytree(site, copy)
    results = json.loads((copy / "results.json").read_text())
    for policy in results["policies"]:
        if policy["name"] == "zero":
            policy.update(kind="registered", target=str(tmp_path / "gone" / "policy.toml"))
    (copy / "results.json").write_text(json.dumps(results))
    removed = list((copy / "report" / "replays").glob("zero__*"))
    for cached in removed:
        cached.unlink()
    messages: list[str] = []
    build_report(copy, messages.append, workers=1)
    assert [m for m in messages if m.startswith("warning: no replays of zero")], messages
    assert "could not be rebuilt here" in (copy / "report" / "policy-zero.html").read_text()
    assert "could not be rebuilt" not in (copy / "report" / "policy-dsc.html").read_text()  # from the cache
    assert [m for m in messages if m.startswith("rerunning")] == [
        f"rerunning {len(removed)} episode(s) for the replays in {len({f.name.split('__')[1] for f in removed})} "
        f"batch(es) ({len(list((site / 'report' / 'replays').iterdir())) - len(removed)} cached)"
    ]


def test_the_policy_page_shows_its_configuration_and_skips_what_cannot_run(site):
    html = (site / "report" / "policy-dsc.html").read_text()
    assert "dsc.toml" in html and "[" in html.split("<pre>")[1]  # the TOML it came from
    assert "cannot run" in html  # dsc on no-velocity: no frames, the reason shown
    assert "before its first control period: nothing to replay" in html  # and no rerun of what never stepped
    assert not (site / "report" / "replays" / "dsc__no-velocity__0.json").exists()


def test_score_writes_the_report_unless_told_not_to(site, tmp_path, capsys):
    out = tmp_path / "scored"
    shutil.copytree(site, out)
    shutil.rmtree(out / "report")
    args = [
        "score",
        "--policies",
        ",".join(POLICIES),
        "--scenarios",
        ",".join(SCENARIOS),
        "--seeds",
        "0-1",
        "--duration",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--workers",
        "1",
    ]
    assert cli.main([*args, "--no-report"]) == 0  # every episode resumed: nothing reruns
    pngs = {name: (out / name).read_bytes() for name in PLOTS}  # drawn by ffarm score itself
    assert cli.main([*args, "--no-plots"]) == 0 and not (out / "report").exists()  # no plots, no report
    assert not (out / "report").exists()
    for name in PLOTS:
        (out / name).unlink()
    capsys.readouterr()
    assert cli.main(args) == 0
    assert (out / "report" / "index.html").is_file()
    # with the report, its worker processes draw the PNGs too: the same files
    assert f"wrote {', '.join(PLOTS)}" in capsys.readouterr().out
    assert {name: (out / name).read_bytes() for name in PLOTS} == pngs


def test_the_error_band_is_the_median_min_and_max_of_the_stepped_episodes(tmp_path):
    def series(name: str, errors: list[float]) -> Path:
        path = tmp_path / f"{name}.npz"
        n = len(errors)
        np.savez(path, time=np.arange(n) * 0.1, position_error=np.array(errors), ee_pos=np.zeros((n, 2)))
        return path

    paths = [series("a", [1.0, 2.0, 3.0]), series("b", [3.0, 4.0]), series("c", [5.0, 6.0, 9.0, 10.0])]
    unstepped, missing = series("d", [100.0]), tmp_path / "absent.npz"
    band = error_band([*paths, unstepped, missing])
    assert band is not None and band.runs == 3
    np.testing.assert_allclose(band.time, [0.0, 0.1, 0.2, 0.3])  # the longest run's axis
    np.testing.assert_allclose(band.median, [3.0, 4.0, 6.0, 10.0])  # a run counts until it ends
    np.testing.assert_allclose(band.low, [1.0, 2.0, 3.0, 10.0])
    np.testing.assert_allclose(band.high, [5.0, 6.0, 9.0, 10.0])
    assert error_band([unstepped, missing]) is None


# -- in a real browser ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="Playwright for Python is not installed (the test extra)"
    )
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


def _open(browser, path: Path):
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    errors: list[str] = []
    page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
    page.on("pageerror", lambda err: errors.append(str(err)))
    page.on("requestfailed", lambda request: errors.append(f"failed: {request.url}"))
    page.goto(path.as_uri())
    page.wait_for_load_state("load")
    return page, errors


def test_every_page_loads_without_errors_and_renders_its_images(browser, site):
    for path in sorted((site / "report").glob("*.html")):
        page, errors = _open(browser, path)
        images = page.eval_on_selector_all("img", "imgs => imgs.map(i => [i.src, i.complete && i.naturalWidth > 0])")
        assert all(ok for _, ok in images), f"{path.name}: images not rendered: {[s for s, ok in images if not ok]}"
        if path.name.startswith("scenario-"):
            assert len(images) == 2
        assert errors == [], f"{path.name}: {errors}"
        page.close()


def test_sorting_a_column_reorders_the_rows(browser, site):
    page, errors = _open(browser, site / "report" / "index.html")
    table = page.locator("table.sortable").first

    def policies():
        return table.locator("tbody tr td:nth-child(2)").all_inner_texts()

    def scores():
        return [
            float(v) for v in table.locator("tbody tr td:nth-child(3)").evaluate_all("c => c.map(x => x.dataset.value)")
        ]

    before = policies()
    table.locator("thead th", has_text="policy").click()
    assert policies() == sorted(before)
    table.locator("thead th", has_text="policy").click()
    assert policies() == sorted(before, reverse=True)
    table.locator("thead th", has_text="score").click()
    assert scores() == sorted(scores())
    table.locator("thead th", has_text="score").click()
    assert scores() == sorted(scores(), reverse=True)
    assert errors == []


def test_a_replay_advances_when_played_and_scrubs(browser, site):
    page, errors = _open(browser, site / "report" / "policy-dsc.html")
    box = page.locator(".replay:has(canvas)").first
    assert box.get_attribute("data-frame") == "0"
    box.locator("button").click()
    page.wait_for_function("box => Number(box.dataset.frame) > 5", arg=box.element_handle(), timeout=20000)
    box.locator("button").click()  # pause
    frame = int(box.get_attribute("data-frame"))
    page.wait_for_timeout(300)
    assert int(box.get_attribute("data-frame")) == frame  # paused: it stays
    box.locator("input[type=range]").fill("3")
    assert box.get_attribute("data-frame") == "3"
    drawn = box.locator("canvas.robot").evaluate(
        "c => { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;"
        " for (let i = 3; i < d.length; i += 4) n += d[i] > 0; return n; }"
    )
    assert drawn > 500  # the robot is drawn
    assert errors == []


def test_screenshot_of_the_index(browser, site, tmp_path):
    page, _ = _open(browser, site / "report" / "index.html")
    shot = tmp_path / "index.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_batched_replay_is_the_replay_alone_also_after_a_payload_grasp():
    from ffarm.environments.registration import load_scenario
    from ffarm.policies import resolve_policy
    from ffarm.report.replay import run_replay, run_replays_batched

    source = resolve_policy("dsc")
    kwargs = {**load_scenario("payload").kwargs, "duration": 10.5}  # the grasp at 10 s changes the robot
    seeds = [0, 3]
    batched = run_replays_batched(source, kwargs, seeds, [None, None])
    alone = [run_replay(source, kwargs, seed) for seed in seeds]
    assert batched == alone
    assert batched[0]["base_size"] != batched[1]["base_size"] or batched[0]["joints"] != batched[1]["joints"]


def test_a_scoring_run_writes_the_replays_the_report_shows_and_they_are_the_reruns(tmp_path):
    """The batch of a whole (policy, scenario) keeps the chosen episodes' frames as it runs: the report reruns
    none of them, and each equals that episode rerun alone (also after a payload's grasp changed the robot)."""
    out, logged = tmp_path / "scored", []
    from ffarm.policies import resolve_policy
    from ffarm.scoring.pipeline import resolve_scenarios, score

    score([resolve_policy("dsc")], resolve_scenarios(["payload"]), [0, 1, 2], out, duration=10.5, replays=True)
    data = Results.load(out)
    chosen = data.chosen_seeds("dsc", "payload")
    assert set(chosen) == {"median", "worst"}
    written = {p.stem for p in (out / "report" / "replays").glob("*.json")}
    assert written == {f"dsc__payload__{seed}" for seed in chosen.values()}
    kept = {
        seed: json.loads((out / "report" / "replays" / f"dsc__payload__{seed}.json").read_text())
        for seed in chosen.values()
    }
    build_report(out, log=logged.append, workers=1)
    assert not any("rerunning" in line for line in logged)  # every replay came from the scoring run
    for seed, cached in kept.items():
        assert cached["config_hash"] == data.record("dsc", "payload", seed).config_hash
        assert cached["replay"]["matches"] is True
        assert replay_task(data, "dsc", "payload", seed).run() == cached["replay"]  # the episode rerun alone


def test_plots_drawn_in_worker_processes_are_the_plots_drawn_here(site, tmp_path):
    copy = tmp_path / "scored"
    shutil.copytree(site, copy)
    build_report(copy, replays=False, workers=1)  # the site was built with two workers
    drawn = sorted((site / "report" / "plots").glob("*.svg"))
    assert len(drawn) == 2 * len(SCENARIOS)
    for svg in drawn:
        assert (copy / "report" / "plots" / svg.name).read_bytes() == svg.read_bytes(), svg.name
