"""The bigger study of issue 16: 1000 Monte Carlo plants with a convergence summary, the
paper gains on α over the full 12 s, and the plan's size and estimate."""

import pytest

from flex_analysis import jobs as J
from flex_analysis import study as S
from flex_analysis.study.findings import _mc_settling
from flex_analysis.study.montecarlo import _convergence
from flex_analysis.study.plots import _running_median
from flex_analysis.study.runs import _run_any


def test_running_median_skips_missing_draws():
    assert _running_median([3.0, None, 1.0, 2.0, 10.0]) == [3.0, 3.0, 2.0, 2.0, 2.5]
    assert _running_median([None, 4.0], ns=[1, 2]) == [None, 4.0]
    assert _running_median([5.0, 1.0, 3.0], ns=[3]) == [3.0]


def test_convergence_grid_and_settling_sentence():
    vals = {"tuned": {"e1_rms_rad": {k: float(k % 7) for k in range(30)}},
            "sclc": {"e1_rms_rad": {k: 1.0 + (k == 3) for k in range(30)}}}
    conv = _convergence(vals, 30)
    assert conv["n"] == [5, 10, 20, 30]
    assert conv["median"]["tuned"]["e1_rms_rad"] == _running_median(
        [float(k % 7) for k in range(30)], [5, 10, 20, 30])
    text = _mc_settling(conv)
    # from 10 to 30 draws: tuned's median 2 → 3 (33 %), sclc's 1 → 1
    assert text.startswith("Monte Carlo convergence: from 10 to 30 draws")
    assert "33 %" in text and "e1_rms_rad of tuned" in text


def test_an_ablation_on_the_first_draws_only_stops_its_medians_there():
    vals = {"sclc": {"e1_rms_rad": {k: 1.0 for k in range(30)}},
            "abl": {"e1_rms_rad": {k: float(k) for k in range(8)}}}  # 8 draws of 30
    conv = _convergence(vals, 30)
    assert conv["median"]["abl"]["e1_rms_rad"] == [2.0, None, None, None]  # n = 5 only
    # the settling sentence compares only what ran to the end: sclc does not move
    assert "at most 0 %" in _mc_settling(conv)
    from flex_analysis.study.montecarlo import _mc_section

    res = [({"key": (name, k)}, {"metrics": dict(outcome="finished", diverged=False,
                                                 **{m: 1.0 + k for m in S.MC_METRICS})})
           for k in range(6) for name in ("sclc", "abl") if name == "sclc" or k < 2]
    out = _mc_section(res, dict(mc_draws=6))
    assert out["draws_by"] == {"sclc": 6, "abl": 2} and out["n_draws"] == 6
    assert out["paired_by"]["abl"]["e1_rms_rad"]["n"] == 2  # paired on its own draws


def test_full_plan_has_1000_plants_and_the_12_s_paper_rotor_run():
    P = S._sizes(False)
    plan = S._plan(P, S.SCENARIOS)
    mc = [j for j in plan if j["section"] == "mc"]
    n_configs = len(P["mc_configs"])  # tuned, sclc, residual
    assert P["mc_draws"] == 1000 and n_configs == 3
    assert P["mc_ablations"] == {"residual_nn_off": 200}  # on the first 200 plants
    assert len(mc) == n_configs * 1000 + 200
    by = {}
    for j in mc:
        by.setdefault(j["key"][0], []).append(j["key"][1])
    assert by["residual_nn_off"] == list(range(200)) and by["sclc"] == list(range(1000))
    # the same distribution as before: draw k is the same plant whatever the size
    draw49 = [j for j in mc if j["key"][1] == 49]
    assert len(draw49) == 4 and all(j["params"] == S.mc_draw(49).to_dict() for j in draw49)
    pr = [j for j in plan if j["section"] == "claims_short" and j["key"] == "paper_rotor_20us"]
    assert len(pr) == 1 and pr[0]["duration"] == P["claims_s"] == 12.0
    assert pr[0]["cost"] == pytest.approx(12.0 / 2e-5)
    # the estimate of the plan: its size, and its longest job
    est = J.Runner(workers=2, progress=False).estimate(_run_any, plan)
    assert est["to_run"] == len(plan) > 2000
    longest = max(plan, key=lambda j: j.get("cost", 1.0))  # the residual set's 20 trials
    assert longest["cost"] >= 6e5  # (the 12 s run at 20 µs is 6e5 periods)
    assert est["longest_s"] == pytest.approx(longest["cost"] * J.DEFAULT_SECONDS_PER_COST)
    total = sum(j.get("cost", 1.0) for j in plan) * J.DEFAULT_SECONDS_PER_COST
    assert total / 2 <= est["seconds"] < total / 2 + est["longest_s"]


@pytest.mark.parametrize("cores", [1, 2])
def test_study_figures_are_drawn_apart_and_a_failing_one_is_logged(tmp_path, monkeypatch,
                                                                   cores):
    from flex_analysis.study import plots

    def boom(*_):
        raise RuntimeError("no axes")

    def one(out_dir, *_):
        path = out_dir / "fig_one.png"
        path.write_bytes(b"png")
        return path

    monkeypatch.setattr(plots, "_fig_lr", boom)
    monkeypatch.setattr(plots, "_fig_mc", one)
    monkeypatch.setattr(plots.os, "cpu_count", lambda: cores)
    data: dict = {}
    made = plots._figures(tmp_path, data, {}, {})  # no data: every other figure is skipped
    assert made == [tmp_path / "fig_one.png"] and (tmp_path / "fig_one.png").exists()
    assert data["errors"] == [dict(job="figure _fig_lr", error="RuntimeError: no axes")]
