"""The Module 3 experiments' runner (scenarios.experiments.common) and their claim checks: seeds
aggregated, configurations shared through the cache by their resolved env, the training trials
recorded beside the evaluation, and each paper claim's verdict computed from the numbers."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from scenarios.experiments import common, fig10, fig11, table6
from twin.scenario import load_scenario


def budget(tmp_path, **kw):
    base = dict(seeds=(0,), steps=150, eval_every=150, eval_trials=1, algo="td3", cache=str(tmp_path))
    return common.Budget(**{**base, **kw})


def test_aggregate_gives_mean_std_min_max_per_part_over_seeds():
    def run(steps, outage):
        s = {k: 0.0 for k in common.SUMMARY_KEYS} | {
            "avg_steps": steps,
            "outage_ratio": outage,
            "ap_share": [0.4, 0.6],
        }
        return {"train": s, "eval": s, "eval_paper_run": s}

    st = common.aggregate([run(100.0, 0.0), run(200.0, 0.1), run(300.0, 0.2)])
    a = st["eval"]["avg_steps"]
    assert a["mean"] == 200.0 and a["min"] == 100.0 and a["max"] == 300.0 and a["n"] == 3
    assert a["std"] == pytest.approx((2 / 3 * 100**2) ** 0.5)
    assert st["train"]["ap1_share"]["mean"] == pytest.approx(0.4)
    assert common.ms(st, "eval", "avg_steps") == "200.0 ± 81.6"


def test_verdict_says_whether_the_paper_direction_reproduces():
    assert common.verdict(-20.0, -43.0).startswith("reproduces")
    assert common.verdict(+5.0, -43.0).startswith("does NOT")
    assert common.verdict(0.0, 12.0).startswith("does NOT")
    assert common.verdict(None, 12.0) == "n/a"
    assert common.rel_change(110.0, 100.0) == pytest.approx(10.0)


def test_the_same_resolved_configuration_is_one_cache_entry_across_experiments(tmp_path):
    # fig11's "best" bar, table5's S2 row, table6's 10 dB row: one training run, not three
    from edge.training import make_env

    sc, b = load_scenario("s2"), budget(tmp_path)
    keys = [
        common.config_key(make_env(sc, **kw).core, b, 0)
        for kw in (
            {**fig11.CONFIGS["best"], "assoc_control": "robot", "initial_ap": "best"},
            {"strategy": "best", "omega": 1.0, "kappa": 1.0, "outage_db": 10.0, "initial_ap": "best"},
            {"strategy": "best", "initial_ap": "best", "train_layout": None}.__class__(
                strategy="best", initial_ap="best"
            ),
        )
    ]
    assert keys[0] == keys[1] == keys[2]
    other = common.config_key(make_env(sc, **fig11.CONFIGS["best_omega2"]).core, b, 0)
    assert other != keys[0] and other["omega"] == 2.0
    assert common.config_key(make_env(sc, strategy="best").core, b, 1) != keys[0]  # the seed
    quiet_ap = common.config_key(make_env(sc, strategy="best").core, budget(tmp_path, ap_noise=0.02), 0)
    assert quiet_ap != keys[0] and quiet_ap["ap_noise"] == 0.02 and keys[0]["ap_noise"] is None


def test_run_config_records_training_trials_evaluates_and_reuses_its_cache(tmp_path, monkeypatch):
    sc, b = load_scenario("s2"), budget(tmp_path)
    res = common.run_config(sc, b, 0, strategy="best", max_steps=60, log=lambda *_: None)
    assert res["env_steps"] == 150 and res["train_trials"] >= 2  # 60-step trials (the cap) in 150 steps
    assert res["train"]["trials"] == res["train_trials"] and res["eval"]["trials"] == 1
    assert res["eval_paper_run"]["trials"] == common.PAPER_RUN_TRIALS
    (entry,) = tmp_path.glob("s2-*.json")
    assert json.loads(entry.read_text())["key"] == res["key"] and entry.with_suffix(".pt").is_file()

    import edge.learner

    def no_training(*a, **kw):
        raise AssertionError("a cached configuration was trained again")

    monkeypatch.setattr(edge.learner, "make_learner", no_training)
    again = common.run_config(sc, b, 0, strategy="best", max_steps=60, log=lambda *_: None)
    assert again["eval"] == res["eval"] and res["eval_best_snr"] is None
    monkeypatch.undo()
    # a learned configuration is also evaluated with best-SNR's AP choice, on the same trials
    import edge.training

    calls, real = [], edge.training.evaluate

    def spy(policy, env, n, seed=0, **kw):
        calls.append((env.core.strategy, n, seed, "options_list" in kw))
        return real(policy, env, n, seed=seed, **kw)

    monkeypatch.setattr(edge.training, "evaluate", spy)
    learned = common.run_config(sc, b, 0, strategy="learned", max_steps=60, log=lambda *_: None)
    assert learned["eval_best_snr"]["trials"] == learned["eval"]["trials"] == 1
    assert calls[-1] == ("best", 1, 1000, False) and ("learned", 1, 1000, False) in calls


def test_budget_flags_are_checked_and_quick_is_small():
    p = common.experiment_parser("x", "")
    b = common.resolve_budget(p.parse_args(["--quick"]))
    assert b.seeds == (0,) and b.steps == 2_000 and b.eval_trials == 3
    with pytest.raises(common.ArgError, match="--algo"):
        common.resolve_budget(p.parse_args(["--algo", "ppo"]))
    with pytest.raises(common.ArgError, match="--seeds"):
        common.resolve_budget(p.parse_args(["--seeds", "1", "1"]))
    with pytest.raises(common.ArgError, match="--ap-noise"):
        common.resolve_budget(p.parse_args(["--ap-noise", "3"]))
    assert common.resolve_budget(p.parse_args(["--ap-noise", "0.02"])).ap_noise == 0.02


def stats(**means):
    return {
        part: {k: {"mean": v, "std": 0.0, "min": v, "max": v, "n": 1} for k, v in means.items()}
        for part in ("train", "eval", "eval_paper_run")
    }


def test_fig11_reports_each_claim_against_the_paper():
    results = {
        "closest": {"stats": stats(avg_steps=200.0), "runs": []},
        "best": {"stats": stats(avg_steps=120.0), "runs": []},
        "best_omega2": {"stats": stats(avg_steps=126.0), "runs": []},
        "best_kappa2": {"stats": stats(avg_steps=110.0), "runs": []},
    }
    text, rel = fig11.report(results, SimpleNamespace(algo="td3", steps=1, seeds=(0,), eval_trials=1))
    by = {r["config"]: r for r in rel}
    assert by["best"]["eval_pct"] == pytest.approx(-40.0) and by["best_omega2"]["eval_pct"] == pytest.approx(
        5.0
    )
    assert "steps best vs closest (paper -43%): training trials reproduces" in text
    assert "best_kappa2 vs best (paper +11%): training trials does NOT reproduce" in text


def test_fig11_checks_the_learned_ap_target_per_seed():
    def run(seed: int, outage: float, steps: float) -> dict:
        ev = {"outage_ratio": outage, "avg_steps": steps, "handovers_per_trial": 2.0, "success_rate": 1.0}
        return {"key": {"seed": seed}, "eval": ev}

    results = {
        "best": {"stats": stats(avg_steps=100.0), "runs": [run(0, 0.10, 100.0), run(1, 0.10, 100.0)]},
        # seed 0 meets both (outage equal, steps 1.1 x); seed 1 has less outage but 1.2 x the steps
        "learned": {"stats": stats(avg_steps=115.0), "runs": [run(0, 0.10, 110.0), run(1, 0.05, 120.0)]},
    }
    results["learned"]["runs"][0]["eval_best_snr"] = {"outage_ratio": 0.14}  # the same actor, best-SNR
    text, _ = fig11.report(results, SimpleNamespace(algo="td3", steps=1, seeds=(0, 1), eval_trials=1))
    lvb = fig11.learned_vs_best(results)
    assert (lvb["meets"], lvb["of"]) == (1, 2)
    assert [(e["outage_ok"], e["steps_ok"]) for e in lvb["seeds"]] == [(True, True), (True, False)]
    assert "met on 1 of 2 seeds" in text and "steps 120.0 vs 100.0 (miss)" in text
    assert [e["same_actor_outage"] for e in lvb["seeds"]] == [[0.10, 0.14], None]
    assert "the learned actor with best-SNR's choice: outage 0.140" in text
    # the means over both seeds: outage 0.075 vs 0.10, steps 115 vs 100 (> 110): not met
    assert lvb["mean"]["outage"] == pytest.approx([0.075, 0.10]) and not lvb["mean"]["steps_ok"]
    assert "mean over those seeds: outage 0.075 vs 0.100 (ok), steps 115.0 vs 100.0 (miss): not met" in text
    assert fig11.learned_vs_best({"best": results["best"]}) is None


def test_table6_outage_claim_needs_growth_with_lambda():
    b = SimpleNamespace(algo="td3", steps=1, seeds=(0,))
    grows = {
        f"{lam}dB": {"stats": stats(outage_ratio=o, avg_steps=1.0)}
        for lam, o in ((5, 0.0), (10, 0.02), (15, 0.4))
    }
    flat = {
        f"{lam}dB": {"stats": stats(outage_ratio=o, avg_steps=1.0)}
        for lam, o in ((5, 0.1), (10, 0.05), (15, 0.1))
    }
    assert table6.report(grows, b)[1]["eval_grows"] is True
    assert table6.report(flat, b)[1]["eval_grows"] is False


def test_fig10_twins_and_the_reward_drop_claim():
    sc = load_scenario("s2")
    every = fig10.twins(sc)
    assert len(every) == 1 + 4 * 4 + 4 and set(fig10.REDUCED) <= set(every)
    assert every["scale 0.5"][0].w_m == pytest.approx(sc.obstacles[0].w_m * 0.5)
    b = SimpleNamespace(algo="td3", steps=1, seeds=(0,))
    res = {
        "true": {"iou": 1.0, "stats": stats(avg_step_reward_db=10.0, avg_steps=1.0, success_rate=1.0)},
        "a": {"iou": 0.8, "stats": stats(avg_step_reward_db=9.5, avg_steps=1.0, success_rate=1.0)},
        "b": {"iou": 0.4, "stats": stats(avg_step_reward_db=8.0, avg_steps=1.0, success_rate=1.0)},
    }
    text, claim = fig10.report(res, b)
    assert res["b"]["reward_drop_pct"]["eval"] == pytest.approx(20.0)
    assert claim["worst"] == (0.4, pytest.approx(20.0)) and claim["corr_iou_drop"] < 0
    assert "reproduces the paper's direction" in text


def test_the_plots_are_written(tmp_path):
    res = {
        f"{lam}dB": {
            "paper": {"steps": 900.0, "reward": 30.0, "outage": 0.1},
            "stats": stats(outage_ratio=0.1, avg_steps=100.0, avg_step_reward_db=5.0),
            "runs": [{"train": {"avg_steps": 100.0}, "eval": {"avg_steps": 90.0}}],
        }
        for lam in (5, 10, 15)
    }
    table6.plot(res, str(tmp_path / "t6.png"))
    fig11.plot(res, str(tmp_path / "f11.png"))
    assert (tmp_path / "t6.png").stat().st_size > 1000 and (tmp_path / "f11.png").stat().st_size > 1000


def test_oracle_runs_from_its_cli_and_drives_close_to_its_bound(tmp_path):
    # The bound is (path length - arrival radius) / (lv_max x dt) on the A* path of a 0.05 m grid;
    # the driven robot starts and stops off the grid's cell centres, so it may beat the bound by the
    # snapping (two cells: 0.1 m / 0.022 m per step = 5 steps), never by more. Pure pursuit at top
    # speed on a path without detours stays within 20 % of it.
    from scenarios.experiments import oracle

    out = tmp_path / "oracle.json"
    assert oracle.main(["--quick", "--json", str(out)]) == 0
    results = json.loads(out.read_text())["results"]
    assert [r["scenario"] for r in results] == ["S1", "S2"]
    for r in results:
        for label in ("plain", "rf_aware"):
            run = r[label]["scenario_run"]
            steps, bound = run["executed"]["steps"], run["bound_steps"]
            assert run["executed"]["arrived"], (r["scenario"], label)
            assert bound - 5 <= steps <= 1.2 * bound, (r["scenario"], label, run)


def test_fig11_passes_the_handover_weight_to_the_learned_bar_only(tmp_path, monkeypatch):
    from edge.policy import HandoverRule

    seen = {}

    def fake_grid(grid, budget):
        seen.update(grid)
        raise common.ArgError("stop here")  # the grid is all this test needs

    monkeypatch.setattr(fig11, "run_grid", fake_grid)
    argv = ["--configs", "best", "learned", "--handover-weight", "2", "--cache", str(tmp_path)]
    with pytest.raises(common.ArgError, match="stop here"):
        fig11.main(argv)
    assert seen["learned"][1]["ap_rule"] == HandoverRule(handover_weight=2.0)
    assert "ap_rule" not in seen["best"][1]  # closest / best ignore the rule


def test_a_handover_weight_gets_a_key_of_its_own_and_off_keeps_the_old_one(tmp_path):
    from edge.policy import HandoverRule
    from edge.training import make_env

    sc, b = load_scenario("s4"), budget(tmp_path)

    def key(weight):
        rule = {} if weight == "floor" else {"ap_rule": HandoverRule(handover_weight=weight)}
        return common.config_key(make_env(sc, strategy="learned", **rule).core, b, 0)

    off, on, floor = key(0.0), key(5.0), key("floor")
    assert "handover_weight" not in off["config"]["ap_rule"] and off["version"] == 5
    assert on["config"]["ap_rule"]["handover_weight"] == 5.0 and on != off
    # S4's own weight (its [reward] handover_weight, 2) is the key of an explicit 2: one cache entry
    assert floor == key(2.0) and floor["config"]["ap_rule"]["handover_weight"] == 2.0
