"""The CLI's exit codes: 0 success, 2 a user error, 1 a bug, 3 results that differ, 130 Ctrl-C.

Every error is one line on stderr.  A user error is an OccbenchError, or an OS error naming one of
the user's paths; anything else, a ValueError from deep inside a stage included, is a bug in
occbench and says so.  Nothing here renders: the internal errors are injected before any work.
"""
import errno
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest
import yaml

from benchmark.run import cli
from benchmark.core.camera import Camera
from benchmark.run.cli import EXIT_BUG, EXIT_CODES, EXIT_INTERRUPTED, EXIT_USER, main
from benchmark.data.writer import DatasetWriter
from scene_edits import edit

ROOT = Path(__file__).resolve().parent.parent


def stderr_lines(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def test_success_is_0(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("va_ica") and "pnp_sqpnp" in out


def test_a_bad_scene_key_is_2_naming_the_file_and_key(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(edit("camera.sensor.iso", 100)))
    assert main(["--quiet", "render", str(path), "--out", str(tmp_path / "out")]) == 2
    (line,) = stderr_lines(capsys)
    assert line.startswith("occbench: error: ") and str(path) in line and "camera.sensor.iso" in line
    assert "bug" not in line and not (tmp_path / "out").exists()


def _boom(exc):
    def raiser(*_a, **_k):
        raise exc
    return raiser


@pytest.mark.parametrize("exc", [RuntimeError("boom"), ValueError("operands could not be broadcast"),
                                 KeyError("u_px")], ids=["RuntimeError", "ValueError", "KeyError"])
def test_an_internal_error_deep_in_a_stage_is_1_and_one_line(tmp_path, capsys, monkeypatch, exc):
    # Camera.sees: called by geometry.visible, by the render plan's visibility check
    monkeypatch.setattr(Camera, "sees", _boom(exc))
    out = tmp_path / "out"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out)]) == 1
    (line,) = stderr_lines(capsys)
    assert "a bug in occbench" in line and type(exc).__name__ in line and "--debug" in line, line
    assert "Traceback" not in line and not out.exists()


def test_debug_after_the_command_shows_the_traceback(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(Camera, "sees", _boom(RuntimeError("boom")))
    with pytest.raises(RuntimeError, match="boom"):
        main(["render", "scenes/ci-small.yaml", "--out", str(tmp_path / "o"), "--quiet", "--debug"])
    args = cli.build_parser().parse_args(["--quiet", "render", "s.yaml", "--out", "o", "--debug"])
    assert args.quiet and args.debug                  # one before the command, one after
    args = cli.build_parser().parse_args(["render", "s.yaml", "--out", "o"])
    assert not args.quiet and not args.debug


def test_ctrl_c_is_130(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(Camera, "sees", _boom(KeyboardInterrupt()))
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(tmp_path / "o")]) == 130
    (line,) = stderr_lines(capsys)
    assert "interrupted" in line


USER_OS = [(errno.ENOENT, "No such file or directory"), (errno.EACCES, "Permission denied"),
           (errno.EPERM, "Operation not permitted"), (errno.EROFS, "Read-only file system"),
           (errno.EISDIR, "Is a directory"), (errno.ENOTDIR, "Not a directory"),
           (errno.EEXIST, "File exists"), (errno.ENOSPC, "No space left on device"),
           (errno.ENAMETOOLONG, "File name too long"), (errno.ELOOP, "Too many levels of symbolic links")]


@pytest.mark.parametrize("code,text", USER_OS, ids=[errno.errorcode[c] for c, _ in USER_OS])
def test_os_errors_on_the_users_paths_are_2_naming_the_path(tmp_path, capsys, monkeypatch, code, text):
    where = str(tmp_path / "ro" / ".occbench.lock")
    monkeypatch.setattr(DatasetWriter, "__init__", _boom(OSError(code, text, where)))
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(tmp_path / "ro")]) == 2
    (line,) = stderr_lines(capsys)
    assert line == f"occbench: error: {where}: {text}"


@pytest.mark.parametrize("exc", [OSError(errno.EIO, "Input/output error", "/some/file"),
                                 PermissionError(errno.EPERM, "Operation not permitted")],
                         ids=["EIO", "no-path"])
def test_other_os_errors_are_bugs(tmp_path, capsys, monkeypatch, exc):
    monkeypatch.setattr(DatasetWriter, "__init__", _boom(exc))
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(tmp_path / "o")]) == 1
    (line,) = stderr_lines(capsys)
    assert "a bug in occbench" in line


# ----------------------------------------------------------------------- leaderboard --check
def _fake_regeneration(monkeypatch, change):
    """`leaderboard --check` regenerates into a temporary folder: here that writes the committed
    ci-small figures again, edited by ``change`` (a fresh run that drifted), instead of rendering."""
    from benchmark.run import leaderboard as lb

    def regenerate(results, data, scenes, **_kw):
        for name in scenes:
            m = pd.read_csv(ROOT / "results" / name / "metrics.csv")
            change(m)
            (Path(results) / name).mkdir(parents=True)
            m.to_csv(Path(results) / name / "metrics.csv", index=False)
        return Path(results) / "LEADERBOARD.md"

    monkeypatch.setattr(lb, "leaderboard", regenerate)


def _committed(tmp_path) -> Path:
    results = tmp_path / "results"
    (results / "ci-small").mkdir(parents=True)
    shutil.copy(ROOT / "results" / "ci-small" / "metrics.csv", results / "ci-small" / "metrics.csv")
    return results


def _scale(col, factor, solver="pnp_sqpnp", led_count=9):
    def change(m):
        row = (m.solver == solver) & (m.led_count == led_count)
        assert row.sum() == 1
        m[col] = m[col].astype(float)
        m.loc[row, col] *= factor
    return change


CHECK = ["--quiet", "leaderboard", "--check", "--scene", "ci-small"]


@pytest.mark.parametrize("solver,col,factor", [("pnp_sqpnp", "rmse_3d_m", 1.5),
                                               ("rss_trilateration", "rmse_x_m", 1.05),
                                               ("pnp_sqpnp", "fail_rate", None)])
def test_leaderboard_check_exits_3_naming_the_drifted_figure(tmp_path, capsys, monkeypatch, solver, col,
                                                           factor):
    results = _committed(tmp_path)
    if factor is None:           # a rate must agree exactly: one more failure in four frames
        def change(m):
            m[col] = m[col].astype(float)
            m.loc[(m.solver == solver) & (m.led_count == 9), col] += 0.25
    else:
        change = _scale(col, factor, solver)
    _fake_regeneration(monkeypatch, change)
    assert main([*CHECK, "--results", str(results)]) == 3
    err = stderr_lines(capsys)
    assert len(err) == 2, err
    assert err[0].startswith(f"occbench: differs: {results / 'ci-small' / 'metrics.csv'}: {col} at "
                             f"solver={solver}, led_count=9: committed "), err[0]
    assert re.search(r"1 figure\(s\) in .* are not reproduced", err[1])


@pytest.mark.parametrize("change", [lambda m: None, _scale("rmse_3d_m", 1.01),
                                    _scale("rmse_x_m", 1.1), _scale("median_time_ms", 10.0)],
                         ids=["same", "within 2 %", "within 0.2 mm", "time (never compared)"])
def test_leaderboard_check_passes_what_reproduces(tmp_path, capsys, monkeypatch, change):
    results = _committed(tmp_path)
    _fake_regeneration(monkeypatch, change)
    assert main([*CHECK, "--results", str(results)]) == 0
    assert "reproduces" in capsys.readouterr().out


# ------------------------------------------------------------------------- documented codes
def test_every_exit_code_is_documented_in_help_and_readme():
    epilog = cli.build_parser().epilog
    readme = (ROOT / "README.md").read_text()
    (line,) = [p for p in readme.split("\n\n") if p.startswith("Exit codes:")]
    for code in EXIT_CODES:
        assert re.search(rf"^\s+{code}\s", epilog, re.M), code
        assert re.search(rf"\b{code}\b", line), code


# ------------------------------------------------------------- every command, every exit code
#: command -> (its arguments, the library function it hands the work to: where a fault is injected)
COMMANDS = {
    "render": (["render", "scenes/ci-small.yaml", "--out", "{tmp}/ds"], "benchmark.run.rendering.render_dataset"),
    "evaluate": (["evaluate", "{tmp}/ds", "--out", "{tmp}/r"], "benchmark.run.evaluation.evaluate_dataset"),
    "run": (["run", "scenes/ci-small.yaml", "--out", "{tmp}/r"], "benchmark.run.evaluation.run"),
    "score": (["score", "{tmp}/ds", "{tmp}/est.csv", "--out", "{tmp}/r"],
              "benchmark.run.evaluation.score_estimates"),
    "detect": (["detect", "{tmp}/p.png", "--camera", "{tmp}/camera.json", "--leds", "{tmp}/leds.csv"],
               "benchmark.detect.read_inputs"),
    "locate": (["locate", "{tmp}/p.png", "--camera", "{tmp}/camera.json", "--leds", "{tmp}/leds.csv"],
               "benchmark.run.locate.locate_files"),
    "budget": (["budget", "scenes/paper-exp-realistic.yaml", "--out", "{tmp}/b"], "benchmark.run.budget.run_budget"),
    "leaderboard": (["leaderboard", "--no-render", "--results", "{tmp}/res"],
                    "benchmark.run.leaderboard.leaderboard"),
    "solvers": (["solvers"], "benchmark.solve.registry.available_solvers"),
}


def _args(cmd: str, tmp: Path) -> list[str]:
    return ["--quiet", *(a.format(tmp=tmp) for a in COMMANDS[cmd][0])]


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_every_command_maps_an_internal_fault_to_1_and_ctrl_c_to_130(cmd, tmp_path, capsys, monkeypatch):
    """The fault is injected where the command hands its work to the library: the CLI's own
    mapping is what is tested, for each command."""
    target = COMMANDS[cmd][1]
    monkeypatch.setattr(target, _boom(RuntimeError("injected fault")))
    assert main(_args(cmd, tmp_path)) == EXIT_BUG, cmd
    (line,) = stderr_lines(capsys)
    assert "a bug in occbench" in line and "injected fault" in line, line
    monkeypatch.setattr(target, _boom(KeyboardInterrupt()))
    assert main(_args(cmd, tmp_path)) == EXIT_INTERRUPTED, cmd
    assert "interrupted" in capsys.readouterr().err


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if c not in ("solvers", "leaderboard")])
def test_every_command_maps_a_missing_input_to_2_in_one_line(cmd, tmp_path, capsys):
    """Nothing exists under tmp (no dataset, photo or estimates) or the scene names no preset."""
    args = [a.replace("scenes/ci-small.yaml", str(tmp_path / "none.yaml"))
            .replace("scenes/paper-exp-realistic.yaml", str(tmp_path / "none.yaml")) for a in _args(cmd, tmp_path)]
    assert main(args) == EXIT_USER, cmd
    (line,) = stderr_lines(capsys)
    assert line.startswith("occbench: error: ") and str(tmp_path) in line, line


def test_leaderboard_with_nothing_to_rank_is_2(tmp_path, capsys):
    assert main(_args("leaderboard", tmp_path)) == EXIT_USER
    (line,) = stderr_lines(capsys)
    assert "no scene results to rank" in line


def test_version_is_the_manifests(capsys):
    from benchmark.data.manifest import package_version
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"occbench {package_version()}" != "occbench 0+unknown"
