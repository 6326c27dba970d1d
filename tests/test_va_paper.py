"""``va_ica_paper`` (the study's method alone), ``va_ica``'s polish switch, and solver options given
as text (``--solver va_ica:polish=false``): known answers."""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pandas as pd
import pytest

from benchmark.core.frames import phone_rotation
from benchmark.core.exceptions import SolverError
from benchmark.solve.registry import make_solver, run_spec, split_spec
from solvers import _common as cm
from solvers.ica import IcaParams, ica_minimize
from solvers.view_angle import measured_view_angles, search_box, va_cost
from test_solvers import CAMERAS, observe, random_pose

# A flat phone under LEDs 0, 2, 6 whose frame the seeded ICA solves in the basin of a P3P twin
# 1.43 m from the truth, while the root rule picks the true root.
TWIN = dict(C=np.array([1.62, 1.02, 0.0]), yaw=2.0, ids=[0, 2, 6], frame_id="mirror")


def _twin_frame():
    return observe(CAMERAS["paper"], TWIN["C"], phone_rotation(TWIN["yaw"]), TWIN["ids"],
                   frame_id=TWIN["frame_id"], imu=None)


def _bare_ica(obs):
    """The ICA alone, as va_ica_paper documents it: the default search box, va_ica's random stream
    for the frame, the default parameters."""
    prep = cm.prepare(obs, 3, solver="ica")
    box = search_box(obs, prep.X, 1.0, 0.25, 0.01)
    meas = measured_view_angles(prep.bearings)
    res = ica_minimize(lambda P: va_cost(P, prep.X, meas), box, cm.frame_rng(0, "va_ica", obs.frame_id),
                       IcaParams())
    return res, prep, box


# ------------------------------------------------------------------------------ va_ica_paper
def test_three_leds_the_answer_is_the_icas_own_imperialist_not_a_p3p_root():
    o = _twin_frame()
    ica, prep, box = _bare_ica(o)
    e = make_solver("va_ica_paper").solve(o)
    assert e.ok, e.info
    np.testing.assert_array_equal(e.position_m, ica.x)            # the best imperialist, bit for bit
    assert e.info["cost"] == ica.f < 1e-9                         # a zero of the cost (2.5e-11 rad²)
    assert e.info["box"] == np.round(box, 6).tolist() and box[2, 1] == pytest.approx(2.39)
    # that zero is a P3P twin, not the truth; the ICA stopped 0.23 mm from the closed-form root
    roots = [c for c, _ in cm.three_led_roots(prep.bearings, prep.X)]
    d = np.array([np.linalg.norm(e.position_m - c) for c in roots])
    twin = roots[int(np.argmin(d))]
    assert np.linalg.norm(twin - TWIN["C"]) > 1.0 and 1e-5 < d.min() < 1e-3, d
    # va_ica runs the same ICA, then its root rule returns the true root
    v = make_solver("va_ica").solve(o)
    assert v.info["ica_position"] == np.round(ica.x, 9).tolist()
    assert v.info["root_rule"] == "most-upright" and v.info["ica_root"] != v.info["root_chosen"]
    assert np.linalg.norm(v.position_m - TWIN["C"]) < 1e-12


def test_with_more_leds_it_is_the_same_ica_as_va_ica_without_the_polish():
    cam = CAMERAS["paper"]
    g = np.random.default_rng(12)
    for k, n in enumerate((4, 6, 9)):
        C, R, vis = random_pose(g, cam, n)
        o = observe(cam, C, R, vis[:n], frame_id=f"p{k}")
        p, b = make_solver("va_ica_paper").solve(o), make_solver("va_ica:polish=false").solve(o)
        assert p.ok and b.ok and not b.info["polished"]
        np.testing.assert_array_equal(p.position_m, b.position_m)
        np.testing.assert_array_equal(p.position_m, _bare_ica(o)[0].x)


def test_va_ica_without_polish_returns_the_rules_root_as_p3p_gave_it():
    """polish=False means no LM on the VA cost at 3 LEDs too: the rule's closed-form root is
    returned untouched (with the polish it moves by rounding only)."""
    o = _twin_frame()
    b, v = make_solver("va_ica", polish=False).solve(o), make_solver("va_ica").solve(o)
    assert b.ok and not b.info["polished"] and b.info["root_rule"] == "most-upright"
    prep = cm.prepare(o, 3, solver="x")
    assert any(np.array_equal(b.position_m, c) for c, _ in cm.three_led_roots(prep.bearings, prep.X))
    assert np.linalg.norm(b.position_m - v.position_m) < 1e-12


# ----------------------------------------------------------------------------------- options
def test_options_are_typed_against_the_constructor_and_name_the_solver():
    s = make_solver("va_ica:polish=false,max_decades=400, gamma=0.5")
    assert (s.polish, s.max_decades, s.gamma, s.n_countries) == (False, 400, 0.5, 80)
    assert type(s.max_decades) is int and type(s.gamma) is float
    assert s.name == "va_ica[polish=false,max_decades=400,gamma=0.5]"
    assert s._occbench_spec == ("va_ica:polish=false,max_decades=400,gamma=0.5", {}, "builtin")
    assert make_solver(s.name).max_decades == 400                  # the reported name is a spec too
    assert make_solver("va_ica:polish=TRUE").polish is True
    assert make_solver("va_ica", polish=False).name == "va_ica"    # Python keywords keep the name
    assert split_spec("a/b=c/mine.py:Mine") == ("a/b=c/mine.py:Mine", "")
    assert split_spec("a/mine.py:Mine:z=1") == ("a/mine.py:Mine", "z=1")


@pytest.mark.parametrize("spec, words", [
    ("va_ica:polsh=false", ["unknown option 'polsh'", "polish"]),
    ("va_ica:polish=maybe", ["option polish", "bool (true or false)", "'maybe'"]),
    ("va_ica:max_decades=4.5", ["option max_decades", "int", "'4.5'"]),
    ("va_ica:gamma=wide", ["option gamma", "float", "'wide'"]),
    ("va_ica:gamma=nan", ["option gamma", "finite float"]),
    ("va_ica:box=1", ["option box", "cannot be given as text"]),
    ("va_ica:polish=false,polish=true", ["option polish is given twice"]),
    ("va_ica:polish", ["key=value"]),
    ("va_ica:polish=false,", ["is not key=value"]),
    ("va_icaa:polish=false", ["unknown solver 'va_icaa'"]),
])
def test_a_bad_option_is_one_line_naming_it(spec, words):
    with pytest.raises(SolverError) as ex:
        make_solver(spec)
    msg = str(ex.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    with pytest.raises(SolverError):
        run_spec(spec)


def test_an_option_and_a_keyword_for_the_same_parameter_are_refused():
    with pytest.raises(SolverError, match="max_decades is given twice"):
        make_solver("va_ica:max_decades=10", max_decades=20)


def test_plugin_files_take_options_and_are_not_imported_by_run_spec(tmp_path):
    from benchmark.solve.harness import run_solver

    f = tmp_path / "mine.py"
    f.write_text(textwrap.dedent('''
        import numpy as np
        from benchmark.core.records import Estimate
        class Centre:
            name = "centre"
            def __init__(self, z=0.0, tag="x"):
                self.z, self.tag = z, tag
            def solve(self, obs):
                p = obs.leds.positions.mean(0)
                return Estimate(np.array([p[0], p[1], self.z]))
    '''))
    s = make_solver(f"{f}:Centre:z=0.5,tag=7")
    assert (s.z, s.tag, s.name) == (0.5, "7", "centre[z=0.5,tag=7]")
    spec = run_spec(f"{f}:Centre[z=0.5]")
    assert spec == f"{f.resolve()}:Centre:z=0.5"                  # a string: built in the worker
    with pytest.raises(SolverError, match="no such file"):
        run_spec(f"{tmp_path / 'nope.py'}:Centre:z=0.5")
    r = run_solver(spec, [_twin_frame()], timeout_s=30)[0]
    assert r.ok and r.solver == "centre[z=0.5]" and r.position[2] == 0.5     # its `name`, as made


def test_a_builtin_with_options_still_runs_inline():
    from benchmark.solve.harness import _is_builtin, run_solver

    s = make_solver("va_ica:max_decades=20")
    assert _is_builtin(s)
    r = run_solver(s, [_twin_frame()], timeout_s=30)[0]
    assert r.ok and r.solver == "va_ica[max_decades=20]"


def test_evaluate_refuses_a_mistyped_option_before_touching_the_dataset(tmp_path, monkeypatch, capsys):
    from benchmark.run import cli, evaluation, observe

    def never(*a, **k):
        raise AssertionError("the dataset was opened before the solvers were checked")

    monkeypatch.setattr(observe, "open_dataset", never)
    monkeypatch.setattr(evaluation, "detect_frames", never)
    code = cli.main(["--quiet", "evaluate", str(tmp_path / "ds"), "--out", str(tmp_path / "out"),
                     "--solver", "va_ica_paper", "--solver", "va_ica:polsh=false"])
    err = capsys.readouterr().err
    assert code == 2 and "polsh" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------- end to end
def test_evaluate_with_options_reports_them_and_both_rmses(ci_small_run, tmp_path, monkeypatch):
    """ci-small's errors are 1.2 to 1.7 mm: with a 1.5 mm threshold some frames of each LED count
    land beyond it, and eq. 2 and the success-only RMSE part as the per-frame table says."""
    from benchmark.run import cli
    from benchmark.score import metrics as evaluate

    _, dataset = ci_small_run
    out = tmp_path / "out"
    # the threshold the pipeline passes to score_frames (the scene's setting, by default 0.25 m)
    monkeypatch.setattr(evaluate, "DEFAULT_FAIL_THRESHOLD_M", 0.0015)
    code = cli.main(["--quiet", "evaluate", str(dataset), "--out", str(out),
                     "--solver", "va_ica:polish=false", "--solver", "va_ica_paper"])
    assert code == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["solvers"] == ["va_ica[polish=false]", "va_ica_paper"] and meta["fail_threshold_m"] == 0.0015
    m = pd.read_csv(out / "metrics.csv")
    assert set(m.solver) == {"va_ica[polish=false]", "va_ica_paper"}
    assert (m.fail_threshold_m == 0.0015).all()
    pf = pd.read_csv(out / "per_frame.csv", dtype={"failure": str}, keep_default_na=False)
    parted = 0
    for (solver, k), g in pf.groupby(["solver", "led_count"]):
        r = m[(m.solver == solver) & (m.led_count == k)].iloc[0]
        est = g[g.failure.isin(["", "wrong_root"])]
        good = g[g.failure == ""]
        assert r.n_no_estimate == len(g) - len(est) and r.n_ok == len(good)
        for ax, col in (("x", "ex"), ("y", "ey"), ("z", "ez"), ("3d", "pe_m")):
            assert r[f"rmse_eq2_{ax}_m"] == pytest.approx(np.sqrt(np.mean(est[col].astype(float) ** 2)), rel=1e-8)
            assert r[f"rmse_{ax}_m"] == pytest.approx(np.sqrt(np.mean(good[col].astype(float) ** 2)), rel=1e-8)
        parted += 0 < len(good) < len(est)
        if len(good) < len(est):
            assert r.rmse_eq2_3d_m > r.rmse_3d_m
    assert parted == 4                                 # both solvers, both LED counts
