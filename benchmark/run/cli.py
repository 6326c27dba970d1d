"""``occbench``: argument parsing and error-to-exit-code mapping only; the work is in the library.

Exit codes (:data:`EXIT_CODES`): a user error is an :class:`~benchmark.core.exceptions.OccbenchError` or an
OS error about one of the user's paths, reported as one line; anything else is a bug in occbench,
also one line, with ``--debug`` for the traceback.
"""
from __future__ import annotations

import argparse
import errno
import logging
import os
import sys

from benchmark.core.exceptions import FixRefused, OccbenchError, UsageError

EXIT_OK, EXIT_BUG, EXIT_USER, EXIT_DIFFERS, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = {EXIT_OK: "success", EXIT_BUG: "a bug in occbench (--debug shows the traceback)",
              EXIT_USER: "bad input (one line names the file, key or row)",
              EXIT_DIFFERS: "leaderboard --check: results/ is not reproduced",
              EXIT_INTERRUPTED: "interrupted (Ctrl-C)"}
# OS errors that are the user's to fix when they name a path: missing, not allowed, read-only,
# a folder for a file or the other way round, already there, a full disk or quota, a name too
# long, a loop of links.
FULL_ERRNOS = frozenset({errno.ENOSPC, *([errno.EDQUOT] if hasattr(errno, "EDQUOT") else [])})
USER_ERRNOS = frozenset({errno.ENOENT, errno.EACCES, errno.EPERM, errno.EROFS, errno.EISDIR,
                         errno.ENOTDIR, errno.EEXIST, errno.ENOSPC, errno.ENAMETOOLONG, errno.ELOOP,
                         *([errno.EDQUOT] if hasattr(errno, "EDQUOT") else [])})

EPILOG = """examples:
  occbench run scenes/ci-small.yaml --out out/ci-small      render, evaluate and report a scene
  occbench render scenes/paper-sim.yaml --out data/paper-sim   only make the dataset (resumable)
  occbench evaluate data/paper-sim --out results/paper-sim     score every solver on a dataset
  occbench detect photo.jpg --camera camera.json --leds leds.csv   find and decode LEDs in a photo
  occbench score data/paper-sim estimates.csv --out out/mine   score a solver written elsewhere
  occbench budget scenes/paper-exp-realistic.yaml --out out/budget   each error source alone, then all
  occbench solvers                                             list the available solvers

exit codes:
""" + "\n".join(f"  {k:<4d} {v}" for k, v in EXIT_CODES.items())


def _count(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be at least 1")
    return v


def _seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number > 0")
    return v


def _render_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("rendering")
    g.add_argument("--no-resume", dest="resume", action="store_false",
                   help="re-render everything instead of keeping frames a previous run finished")
    g.add_argument("--resume", dest="resume", action="store_true", default=True,
                   help="keep the frames a previous (possibly interrupted) run finished (default)")
    g.add_argument("--keep-layers", action="store_true",
                   help="also store the linear radiance layers (EXR) so frames can be re-composed")
    g.add_argument("--scale", type=float, metavar="S",
                   help="render at S x the camera's resolution (intrinsics scale consistently)")
    g.add_argument("--spp", type=int, metavar="N", help="samples per pixel (overrides render.spp)")
    g.add_argument("--poses", type=_count, metavar="N", dest="max_poses",
                   help="render only the first N poses (a quick look)")
    g.add_argument("--frames", type=_count, metavar="N", dest="max_frames",
                   help="render only the poses of the first N frames (each pose gives one frame per "
                        "LED count)")
    g.add_argument("--seed", type=int, metavar="S",
                   help="override the scene's seed: for a scene family (random rooms, layouts, "
                        "cameras), another member of the family")
    g.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local: this machine (default); dask: a Dask cluster")
    g.add_argument("--workers", type=_count, metavar="N",
                   help="worker processes (local pool or a dask LocalCluster); default: one process, "
                        "all cores")
    g.add_argument("--scheduler", metavar="ADDR", help="address of a running Dask scheduler, "
                   "e.g. tcp://host:8786 (with --executor dask)")
    g.add_argument("--shards", type=_count, metavar="N",
                   help="store the frames in N tar shards (WebDataset naming: frame_000123.png and "
                        "frame_000123.json with its solver inputs) instead of images/; a task "
                        "renders one shard")
    g.add_argument("--writes", choices=("auto", "client", "workers"), default="auto",
                   help="who writes the frames into --out: client (this process receives every "
                        "byte), workers (each writes its own files and sends back their hashes; "
                        "their file system must see --out at the same path), or auto (default: "
                        "workers for --workers N and a dask LocalCluster, client otherwise)")


def _eval_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("evaluation")
    g.add_argument("--solver", action="append", dest="solvers", metavar="NAME[:OPT=VAL,...]",
                   help="a solver to run (repeatable): a built-in name, an entry point, or "
                        "path/to/file.py:ClassName, optionally followed by :key=value,... for its "
                        "constructor (e.g. va_ica:polish=false,max_decades=400; bools are true/false; "
                        "reported as va_ica[polish=false,max_decades=400]); default: every available "
                        "solver")
    g.add_argument("--mode", choices=("oracle", "decoded"), default=None,
                   help="LED ids from the ground truth (oracle) or decoded from the light (decoded); "
                        "default: the scene's evaluation.mode, else oracle")
    g.add_argument("--timeout", type=_seconds, default=10.0, metavar="S",
                   help="per-frame time limit for a solver, seconds (default 10)")


def _common_args(p: argparse.ArgumentParser, default) -> None:
    """--quiet and --debug, before the command (``default`` False) or after it (``SUPPRESS``: a
    command's parser then leaves what the main parser found alone)."""
    p.add_argument("--quiet", action="store_true", default=default, help="no progress bars")
    p.add_argument("--debug", action="store_true", default=default,
                   help="show the traceback of an error")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="occbench", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="occbench: a physically rendered benchmark for camera-based indoor positioning "
                    "with ceiling LEDs (optical camera communication).")
    from benchmark.data.manifest import package_version       # light: no numerical library
    ap.add_argument("--version", action="version", version=f"occbench {package_version()}",
                    help="print the version (the one every dataset's manifest records) and exit")
    _common_args(ap, False)
    common = argparse.ArgumentParser(add_help=False)
    _common_args(common, argparse.SUPPRESS)
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def command(name: str, **kw) -> argparse.ArgumentParser:      # each takes --quiet, --debug too
        return sub.add_parser(name, parents=[common], **kw)

    p = command("render", help="render a scene into a dataset folder",
                       description="Path-trace a scene file into a dataset (images, camera, LED map, "
                                   "ground truth). Interrupted runs resume where they stopped.")
    p.add_argument("scene", help="scene file (YAML), a preset name such as paper-sim, or a dataset "
                   "folder (resumes / repairs it from the scene its manifest holds)")
    p.add_argument("--out", required=True, help="dataset folder to write")
    _render_args(p)

    p = command("evaluate", help="detect, solve and score a dataset",
                       description="Detect the LEDs in every frame, run the solvers, score them against "
                                   "the ground truth and write metrics, tables and plots.")
    p.add_argument("dataset", help="dataset folder made by `occbench render`")
    p.add_argument("--out", required=True, help="report folder to write")
    _eval_args(p)

    p = command("run", help="render, evaluate and report a scene",
                       description="Render a scene (resuming an earlier run), evaluate every solver and "
                                   "write the report into --out.")
    p.add_argument("scene", help="scene file (YAML), or a preset name such as paper-sim")
    p.add_argument("--out", required=True, help="report folder to write")
    p.add_argument("--dataset", help="where to keep the rendered dataset (default: OUT/dataset)")
    _render_args(p)
    _eval_args(p)

    p = command("detect", help="find (and decode) the LEDs in one image",
                       description="Find the LEDs in a photo or rendered frame and decode their ids; "
                                   "prints one row per LED, or writes them with --out.")
    p.add_argument("image", help="PNG (16-bit raw-like) or JPEG image")
    p.add_argument("--camera", required=True, help="camera.json with K, distortion, resolution_px, row_time_s")
    p.add_argument("--leds", required=True, help="leds.csv: led_id,x_m,y_m,z_m,radius_m,frequency_hz")
    p.add_argument("--out", help="write the detections to this CSV instead of printing them")

    p = command("locate", help="locate the camera from a photo of mapped LEDs",
                       description="Detect and decode the LEDs in a photo, solve the camera's pose "
                                   "and print its position (m, the LED map's frame), orientation "
                                   "(yaw/pitch/roll and quaternion of R_wc, camera to world, OpenCV "
                                   "camera axes), the LEDs used with their reprojection residuals, and "
                                   "the position's 1-sigma uncertainty (Cramer-Rao bound at the "
                                   "measured centroid noise).")
    p.add_argument("photo", help="PNG or JPEG photo, the camera's way up (scaled is fine)")
    p.add_argument("--camera", required=True, help="camera.json with K, distortion, resolution_px, row_time_s")
    p.add_argument("--leds", required=True, help="leds.csv: led_id,x_m,y_m,z_m,radius_m,frequency_hz "
                   "(right-handed, z up)")
    p.add_argument("--solver", default="p3p_lambdatwist", metavar="NAME[:OPT=VAL,...]",
                   help="the solver (as for evaluate; default p3p_lambdatwist: RANSAC drops a misread "
                        "id, then the maximum-likelihood pose)")
    p.add_argument("--imu", metavar="GX,GY,GZ[,YAW_DEG]",
                   help="gravity in the camera frame (towards the floor) and optionally the compass "
                        "yaw of the camera's x axis (degrees): breaks the 3-LED tie; aoa_imu needs both")
    p.add_argument("--margin", type=float, default=0.1, metavar="M",
                   help="refuse a fix less than M metres below the LEDs it used (default 0.1)")
    p.add_argument("--centroid-sigma", type=float, metavar="PX",
                   help="each centroid's 1-sigma (px) for the residual test, instead of the detector's "
                        "estimate from the blob's own signal and size")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object, also on any error: ok false, status refused (with the "
                        "failed test) or error")

    p = command("score", help="score an estimates CSV made by an external solver",
                       description="Validate and score estimates written by a solver in any language "
                                   "(frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms) exactly like a built-in.")
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("estimates", help="estimates CSV")
    p.add_argument("--out", required=True, help="report folder to write")
    p.add_argument("--name", help="solver name to report (default: the CSV's file name)")
    p.add_argument("--mode", choices=("oracle", "decoded"), default=None,
                   help="how the detector (whose LEDs the bound is built on) gets LED ids, as in "
                        "evaluate (default: the scene's evaluation.mode, else oracle)")

    p = command("leaderboard", help="regenerate results/ and the leaderboards",
                       description="Render what is missing, evaluate every built-in solver on each "
                                   "leaderboard scene, and write results/<scene>/, "
                                   "results/LEADERBOARD.md and results/index.html. With --check, "
                                   "regenerate into a temporary folder instead and fail (exit code "
                                   f"{EXIT_DIFFERS}), naming the file and figure, where results/ "
                                   "differs.")
    p.add_argument("--scene", action="append", dest="scenes", metavar="NAME",
                   help="a scene to (re)generate (repeatable; default: paper-sim, paper-exp, ci-small)")
    p.add_argument("--check", action="store_true",
                   help=f"verify results/ instead of writing it; exit code {EXIT_DIFFERS} where it differs")
    p.add_argument("--no-render", dest="render", action="store_false",
                   help="only re-rank the scene results already in results/")
    p.add_argument("--results", default="results", help="results folder (default: results)")
    p.add_argument("--data", default="data", help="dataset cache folder (default: data)")

    p = command("budget", help="the error budget: each error source alone, then all",
                description="Run the scene with each of its error sources alone and with all "
                            "of them (sources that change only what the solver is told reuse "
                            "the rendered images), and write budget.csv, budget.png and "
                            "cost.csv into --out. A rerun skips the sources already done.")
    p.add_argument("scene", help="scene file (YAML) with an errors: section, or a preset name")
    p.add_argument("--out", required=True, help="budget folder to write")
    p.add_argument("--scale", type=float, metavar="S", help="render at S x the camera's resolution")
    p.add_argument("--spp", type=int, metavar="N", help="samples per pixel (overrides render.spp)")
    _eval_args(p)

    p = command("solvers", help="list the available solvers",
                description="List built-in and installed solvers with what each uses.")
    p.add_argument("--options", action="store_true",
                   help="also list each solver's options: name, type, default and the range that "
                        "--solver NAME:OPT=VAL is checked against before any work")
    return ap


def _scene(args):
    from benchmark.data.store import location
    from benchmark.scene import load_scene, scene_from_dict

    src = location(args.scene)
    if src.is_dir() and (src / "manifest.json").exists():   # a dataset: resume / repair it
        from benchmark.data.reader import scene_of_dataset

        if getattr(args, "seed", None) is not None:
            raise UsageError(f"--seed: {src} is a dataset; its scene (and seed) are fixed")
        scene, meta = scene_of_dataset(src)
        if (getattr(args, "max_poses", None) is None and getattr(args, "max_frames", None) is None
                and isinstance(meta.get("poses"), int)):
            args.max_poses = meta["poses"]
        if getattr(args, "shards", None) is None and isinstance(meta.get("shards"), int):
            args.shards = meta["shards"]
    else:
        scene = load_scene(args.scene, seed=getattr(args, "seed", None))
    over = {}
    if getattr(args, "scale", None) is not None:
        over["scale"] = args.scale
    if getattr(args, "spp", None) is not None:
        over["spp"] = args.spp
    if over:
        d = scene.to_dict()
        d["render"] = {**d["render"], **over}
        scene = scene_from_dict(d, f"{args.scene} (with --scale/--spp)")
    if getattr(args, "max_frames", None) is not None:
        per_pose = len(scene.leds.led_counts)
        n = -(-args.max_frames // per_pose)
        args.max_poses = n if args.max_poses is None else min(n, args.max_poses)
    return scene


def _render_kw(args) -> dict:
    if args.executor != "dask" and args.scheduler:
        raise UsageError("--scheduler goes with --executor dask")
    return dict(resume=args.resume, keep_layers=args.keep_layers, executor=args.executor,
                workers=args.workers, scheduler=args.scheduler, max_poses=args.max_poses,
                writes=args.writes, shards=args.shards)


def _print_table(table, out: str) -> None:
    cols = [c for c in ("solver", "led_count", "rmse_3d_m", "median_m", "fail_rate", "n_frames")
            if c in table.columns]
    print(table[cols].to_string(index=False, float_format=lambda x: f"{x:.4f}"))
    print(f"\nreport written to {str(out).rstrip('/')}/")


def dispatch(args) -> int:
    from benchmark.run import evaluation as pipeline
    from benchmark.run import rendering

    progress = not args.quiet
    if args.command == "render":
        out = rendering.render_dataset(_scene(args), args.out, progress=progress, **_render_kw(args))
        print(f"dataset written to {out}/")
    elif args.command == "evaluate":
        table = pipeline.evaluate_dataset(args.dataset, args.out, solvers=args.solvers, mode=args.mode,
                                          timeout_s=args.timeout, progress=progress)
        _print_table(table, args.out)
    elif args.command == "run":
        table = pipeline.run(_scene(args), args.out, solvers=args.solvers, mode=args.mode,
                             progress=progress, dataset=args.dataset, **_render_kw(args))
        _print_table(table, args.out)
    elif args.command == "budget":
        from benchmark.run.budget import run_budget

        table = run_budget(_scene(args), args.out, solvers=args.solvers, mode=args.mode,
                           progress=progress)
        print(table.to_string(index=False, float_format=lambda x: f"{x:.4f}"))
        print(f"\nbudget written to {args.out}/budget.csv")
    elif args.command == "detect":
        from benchmark.detect import detect_inputs, read_inputs

        inputs = read_inputs(args.image, args.camera, args.leds)
        for note in inputs.notes:
            print(f"occbench: note: {note}", file=sys.stderr)
        df = detect_inputs(inputs)
        if args.out:
            from benchmark.data.store import atomic_write, location
            atomic_write(location(args.out), df.to_csv(index=False))
            print(f"{len(df)} LED(s) written to {args.out}")
        else:
            print(df.to_csv(index=False), end="")
    elif args.command == "locate":
        import json

        from benchmark.run.locate import format_location, locate_files, parse_imu

        try:
            loc = locate_files(args.photo, args.camera, args.leds, args.solver,
                               parse_imu(args.imu) if args.imu else None, margin_m=args.margin,
                               centroid_sigma_px=args.centroid_sigma)
        except BaseException as exc:             # --json: one object on every way out
            if args.json:
                print(json.dumps(locate_error_json(exc)))
            raise
        for note in loc.notes:
            print(f"occbench: note: {note}", file=sys.stderr)
        print(json.dumps(loc.to_json()) if args.json else format_location(loc, args.photo))
    elif args.command == "score":
        table = pipeline.score_estimates(args.dataset, args.estimates, args.out, name=args.name,
                                         mode=args.mode, progress=progress)
        _print_table(table, args.out)
    elif args.command == "leaderboard":
        return _leaderboard(args, progress)
    elif args.command == "solvers":
        from benchmark.solve.registry import available_solvers, option_table

        for name, info in available_solvers().items():
            print(f"{name:20s} {info.inputs:14s} {info.description}")
            if args.options and info.factory is not None:
                for opt, typ, default, span in option_table(info.factory):
                    print(f"    {opt:22s} {typ:6s} default {default!r:12s} {span}")
    return EXIT_OK


def _leaderboard(args, progress: bool) -> int:
    from benchmark.run import leaderboard as lb

    if not args.check:
        path = lb.leaderboard(args.results, args.data, args.scenes, render=args.render, progress=progress)
        print(f"leaderboard written to {path}")
        return EXIT_OK
    problems = lb.check_leaderboard(args.results, args.data, args.scenes, progress=progress)
    for p in problems:
        print(f"occbench: differs: {p}", file=sys.stderr)
    if problems:
        print(f"occbench: {len(problems)} figure(s) in {args.results}/ are not reproduced; "
              "regenerate with `occbench leaderboard` and commit", file=sys.stderr)
        return EXIT_DIFFERS
    print(f"{args.results}/ reproduces (within {lb.CHECK_RTOL:.0%} / {lb.CHECK_ATOL_M * 1e3:g} mm)")
    return EXIT_OK


def user_error(exc: BaseException) -> str | None:
    """The one line to show when ``exc`` is the user's to fix, else None (a bug in occbench)."""
    if isinstance(exc, OccbenchError):
        return str(exc).splitlines()[0] if str(exc).strip() else type(exc).__name__
    if isinstance(exc, OSError) and exc.errno in USER_ERRNOS and exc.filename is not None:
        where = f"{exc.filename} -> {exc.filename2}" if exc.filename2 is not None else f"{exc.filename}"
        return f"{where}: {exc.strerror or errno.errorcode.get(exc.errno, exc.errno)}"
    if isinstance(exc, OSError) and exc.errno in FULL_ERRNOS:     # a write names no file
        return (f"{exc.strerror or errno.errorcode.get(exc.errno)}: the disk (or quota) is full; free "
                "space or write elsewhere, then rerun the same command (it resumes)")
    return None


def locate_error_json(exc: BaseException) -> dict:
    """``locate --json``'s object when no fix is printed: ``status`` ``refused`` (a fix that failed
    a plausibility test, named in ``test``), ``error`` (the user's to fix), ``interrupted`` or
    ``internal-error`` (a bug in occbench)."""
    if isinstance(exc, KeyboardInterrupt):
        return {"ok": False, "status": "interrupted", "error": "interrupted"}
    msg = user_error(exc)
    if msg is None:
        text = str(exc).strip().splitlines()
        return {"ok": False, "status": "internal-error",
                "error": f"{type(exc).__name__}{': ' + text[0] if text else ''}"}
    if isinstance(exc, FixRefused):
        return {"ok": False, "status": "refused", "test": exc.test, "error": msg}
    return {"ok": False, "status": "error", "error": msg}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(format="occbench: %(levelname)s: %(message)s", level=logging.INFO,
                        stream=sys.stderr)
    for noisy in ("distributed", "tornado", "bokeh"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        return dispatch(args)
    except KeyboardInterrupt:
        print("occbench: interrupted; rerun the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:          # the reader went away (`| head`): quiet, as a Unix tool is
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no error at exit's flush
        return EXIT_OK
    except Exception as exc:  # noqa: BLE001 - the one place errors become exit codes
        msg = user_error(exc)
        if msg is not None:
            print(f"occbench: error: {msg}", file=sys.stderr)
        if args.debug:
            raise
        if msg is not None:
            return EXIT_USER
        text = str(exc).strip().splitlines()
        print(f"occbench: internal error, a bug in occbench: {type(exc).__name__}"
              f"{': ' + text[0] if text else ''} (rerun with --debug for the traceback, and please "
              "report it)", file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
