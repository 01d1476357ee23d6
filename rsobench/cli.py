"""The ``rsobench`` command line: a thin layer over the library.

Exit codes: 0 success, 1 a check failed (``verify``), 2 bad input (a one-line error,
no traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import RsobenchError, SpecError

DEFAULT_SPEC = "iss-small"


def _generate(args) -> int:
    from .dataset.generate import generate
    from .dataset.spec import find_spec, load_spec
    from .dataset.verify import dataset_card

    spec = load_spec(find_spec(args.spec))
    result = generate(spec, out=args.out, workers=args.workers, scheduler=args.scheduler,
                      chunk_size=args.chunk_size, progress=not args.no_progress, archive=args.archive)
    shared = f"{result.shared} given the render of a duplicate rotation, " if result.shared else ""
    restored = f" ({result.restored} from the archive)" if result.restored else ""
    print(f"dataset: {result.folder}  ({result.samples} samples: {result.rendered} rendered, {shared}"
          f"{result.reused} reused{restored}, {result.seconds:.1f} s)")
    print(dataset_card(result.folder))
    return 0


def _verify(args) -> int:
    from .dataset.verify import verify

    problems = verify(args.path)
    for line in problems:
        print(line)
    if problems:
        print(f"{args.path}: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    print(f"{args.path}: OK, every file matches the manifest and the index is consistent")
    return 0


def _preview(args) -> int:
    from .dataset.preview import write_preview

    out = write_preview(args.path, args.out, condition=args.condition, count=args.count, split=args.split)
    print(f"preview: {out}")
    return 0


def _psf_simulate(args) -> int:
    from .sim.stars import simulate_star_frames
    from .dataset.spec import find_spec, load_spec

    spec = load_spec(find_spec(args.spec))
    condition = spec.condition(args.condition) if args.condition else spec.conditions[0]
    frames = simulate_star_frames(spec.star_field(condition), Path(args.out), progress=not args.no_progress)
    print(f"{len(frames)} star frames ({condition.name} of {spec.name}) in {args.out}")
    return 0


def _psf_build(args) -> int:
    from .sim.epsf import build_epsf, write_psf_fits

    if args.kernel_px % 2 == 0:
        raise SpecError("--kernel-px", args.kernel_px, "an odd number of pixels")
    result = build_epsf([Path(f) for f in args.frames], oversampling=args.oversampling,
                        kernel_px=args.kernel_px, maxiters=args.max_iters, progress=not args.no_progress)
    out = Path(args.out)
    preview = Path(args.preview) if args.preview else out.with_suffix(".png")
    write_psf_fits(result, out, preview=preview)
    print(f"ePSF from {result.n_stars} stars: FWHM {result.fwhm_px:.2f} px, "
          f"kernel {result.kernel.shape[0]} x {result.kernel.shape[1]} -> {out} (preview {preview})")
    return 0


def parse_params(items: list[str], option: str = "--param") -> dict:
    """``key=value`` pairs; values are read as TOML (numbers, booleans, strings, lists)."""
    import tomllib

    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SpecError(option, item, "key=value, e.g. iterations=10")
        try:
            params[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            params[key.strip()] = value
    return params


def recovery_params(args) -> dict:
    """``--recovery-param`` pairs, with ``--recovery-checkpoint`` as ``checkpoint``."""
    params = parse_params(args.recovery_param, "--recovery-param")
    if args.recovery_checkpoint:
        params["checkpoint"] = args.recovery_checkpoint
    return params


def _evaluate(args) -> int:
    from .bench.evaluate import evaluate

    params = parse_params(args.param)
    if args.checkpoint:
        params["checkpoint"] = args.checkpoint
    result = evaluate(args.method, args.dataset, split=args.split, condition=args.condition,
                      params=params, out=args.out, batch_size=args.batch_size,
                      progress=not args.no_progress, recovery=args.recovery,
                      recovery_params=recovery_params(args), noise=args.noise, kernel=args.kernel,
                      workers=args.workers, scheduler=args.scheduler)
    _print_record(result)
    return 0


def _score(args) -> int:
    from .bench.score import score

    _print_record(score(args.dataset, args.predictions, task=args.task, split=args.split, condition=args.condition,
                        label=args.label, out=args.out, allow_missing=args.allow_missing))
    return 0


def _print_record(result) -> None:
    """One line of a record's figures, and where it went."""
    r = result.record
    m = r["metrics"]
    where = f"on {r['dataset']['dataset_id']} ({r['condition']}, {r['split']}, {r['samples']} images"
    failed = f", {r['failed']} failed" if r["failed"] else ""
    if r["task"] == "recovery":
        print(f"{r['method']['label']} {where}{failed}): MSE {m['mse']['mean']:.3e}, PSNR {m['psnr']['mean']:.2f} dB, "
              f"SSIM {m['ssim']['mean']:.4f}; footprint MSE {m['mse_footprint']['mean']:.3e}, "
              f"SSIM {m['ssim_footprint']['mean']:.4f}; {1e3 * r['seconds_per_image']:.1f} ms/image")
        if r.get("discrepancy_not_met"):
            print(f"  discrepancy principle not met for {r['discrepancy_not_met']} images "
                  "(see the per-sample results)")
    else:
        a = m["angular_error"]
        print(f"{r['method']['label']} after {r['recovery']['label']} {where}{failed}): angular error mean "
              f"{a['mean']:.3f} rad (std {a['std']:.3f}), median {a['median']:.3f}, within 30 deg "
              f"{100 * a['acc_30deg']:.0f}%; rotation MSE {m['rotation_mse']['mean']:.4f}")
    print(f"record: {result.record_path}")


def _train(args) -> int:
    from .learn.train import train

    result = train(args.method, args.dataset, condition=args.condition, params=parse_params(args.param),
                   epochs=args.epochs, batch_size=args.batch_size, out=args.out, device=args.device, seed=args.seed,
                   progress=not args.no_progress, results=args.results, recovery=args.recovery,
                   recovery_params=recovery_params(args), noise=args.noise)
    how = "stopped early (patience)" if result.stopped_early else f"{result.epochs} epochs"
    resumed = f", resumed after epoch {result.resumed_from}" if result.resumed_from else ""
    print(f"{args.method}: {how}{resumed}; best {result.selection} {result.best_val:.4g} at epoch "
          f"{result.best_epoch}")
    print(f"checkpoints: {result.best} (best), {result.last} (last); log: {result.log}")
    return 0


def readout_options(args):
    """The sensor options of ``restore`` and ``pose`` (see :func:`add_frame_options`)."""
    from .frames import ReadoutOptions

    return ReadoutOptions(gain=args.gain, read_noise=args.read_noise, saturate=args.saturate, exptime=args.exptime,
                          bias=args.bias, sky_e=args.sky_e)


def _restore(args) -> int:
    from .apply import restore_frames

    params = parse_params(args.param)
    if args.checkpoint:
        params["checkpoint"] = args.checkpoint
    for done in restore_frames(args.frames, args.method, params, args.psf, args.out, roi=args.roi,
                               crop_size=args.crop_size, options=readout_options(args)):
        r = done.restoration
        met = r.info.get("discrepancy_met")
        note = "; discrepancy principle not met" if met is False else ""
        print(f"{r.frame.path.name}: ROI {r.roi} ({r.roi.mode}), noise sigma {r.noise_sigma:.3e}{note} -> "
              f"{done.fits}, {done.png}")
    return 0


def _pose(args) -> int:
    from .apply import pose_frames

    params = parse_params(args.param)
    if args.checkpoint:
        params["checkpoint"] = args.checkpoint
    result = pose_frames(args.frames, args.method, params, args.psf, args.out, recovery=args.recovery,
                         recovery_params=recovery_params(args), roi=args.roi, crop_size=args.crop_size,
                         options=readout_options(args))
    for row in result["frames"]:
        matrix = "; ".join(" ".join(f"{v:+.6f}" for v in line) for line in row["R"])
        print(f"{Path(row['file']).name}: R = [{matrix}]  q = ({', '.join(f'{v:+.6f}' for v in row['q'])})  "
              f"euler xyz = ({', '.join(f'{v:+.6f}' for v in row['euler'])}) rad  (ROI {row['ROI_X']},"
              f"{row['ROI_Y']},{row['ROI_W']},{row['ROI_H']} {row['ROIMODE']})")
    transfer = " (a transfer: trained on another recovery variant)" if result["transfer"] else ""
    print(f"{result['method']['label']} after {result['recovery']['label']}{transfer} -> {args.out}")
    return 0


def add_frame_options(parser: argparse.ArgumentParser) -> None:
    """The frames, PSF, region of interest and sensor options of ``restore`` and ``pose``."""
    parser.add_argument("frames", nargs="+", metavar="FRAME", help="FITS frames, or 8/16-bit greyscale PNG or TIFF")
    parser.add_argument("--psf", required=True, help="ePSF kernel FITS of the frames' night (rsobench psf build)")
    parser.add_argument("--roi", default="auto",
                        help="auto (a window on the brightest extended source: a learned method's training frame "
                             "size or --crop-size; else the whole frame), full, or x,y,w,h (0-based column, row)")
    parser.add_argument("--crop-size", default=None, metavar="WxH", help="size of the auto window, e.g. 240x135")
    parser.add_argument("--gain", type=float, default=None, help="e/ADU where the header has no GAIN")
    parser.add_argument("--read-noise", type=float, default=None, help="electrons where the header has no RDNOISE")
    parser.add_argument("--saturate", type=float, default=None,
                        help="ADU of 1.0 (full scale) where the header has no SATURATE (PNG/TIFF: 255 or 65535)")
    parser.add_argument("--exptime", type=float, default=None, help="seconds where the header has no EXPTIME "
                                                                    "(recorded only)")
    parser.add_argument("--bias", type=float, default=None, help="ADU to subtract (default 0: bias removed)")
    parser.add_argument("--sky-e", type=float, default=None,
                        help="sky level, electrons per pixel (default: measured on the region of interest)")


def _leaderboard(args) -> int:
    from .bench.leaderboard import build_leaderboard
    from .study.transfer import write_transfer_tables

    print(build_leaderboard(args.results, args.out))      # SpecError (exit 2) when there is no record
    print(write_transfer_tables(args.results, args.out))
    print(f"tables and plots in {args.out}")
    return 0


def _site(args) -> int:
    from .bench.site import build_site

    out = build_site(args.results, args.out)        # SpecError (exit 2) when there is no board
    print(f"site in {out}: open {out / 'index.html'} in a browser (no server needed)")
    return 0


def _reproduce(args) -> int:
    from .study.reproduce import PROTOCOL_NAMES, reproduce

    from .study.engine import parse_until

    protocols = PROTOCOL_NAMES if args.protocol == "both" else (args.protocol,)
    reproduce(protocols, seeds=args.seeds, device=args.device, cache=args.cache, out=args.out, grid=args.grid,
              plan_only=args.plan, progress=not args.no_progress, until=parse_until(args.until),
              tables_only=args.tables)
    return 0


def _study(args) -> int:
    from .study.engine import Sitting, cache_folder, parse_until, plan, plan_text, rebuild_tables, run_study
    from .study.studies import STUDIES, get_study

    if args.action == "list":
        for study in STUDIES.values():
            print(f"{study.name:12s} board {study.board}/, seeds {' '.join(map(str, study.seeds))}: {study.description}")
        return 0
    if not args.name:
        raise SpecError("study NAME", None, f"one of {', '.join(STUDIES)}")
    study = get_study(args.name)
    until = parse_until(args.until)
    if args.device != "auto":
        from .learn.train import resolve_device

        resolve_device(args.device)
    if args.seeds is not None and (not args.seeds or any(s < 0 for s in args.seeds)):
        raise SpecError("--seeds", args.seeds, "one or more integers >= 0")
    sitting = Sitting(study, Path(args.board or study.board), cache_folder(args.cache),
                      tuple(args.seeds) if args.seeds is not None else study.seeds, args.device,
                      progress=not args.no_progress, borrows=tuple(Path(b) for b in study.borrows))
    if args.action == "plan":
        print(plan_text(study, sitting, plan(study, sitting)))
        return 0
    if args.action == "tables":
        rebuild_tables(study, sitting)
        return 0
    run_study(study, sitting, until)
    return 0


def format_param(value) -> str:
    """A parameter value as ``--param`` reads it back (TOML: ``true``, ``1.01``, ``float32``)."""
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value and all(c.isalnum() or c in "._-" for c in value) else json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(json.dumps(v) if isinstance(v, str) else format_param(v) for v in value) + "]"
    return repr(value) if isinstance(value, float) else str(value)


def _list(args) -> int:
    from .config import load_toml, shipped_file, shipped_names

    rows = []
    if args.what == "specs":
        for name in shipped_names("datasets"):
            data = load_toml(shipped_file("datasets", name), "spec")
            rows.append((name, str(data.get("description", ""))))
    else:
        from .methods.registry import available_methods, baseline_params, method_class

        for name in available_methods():
            try:
                task = getattr(method_class(name), "task", "recovery")
                params = " ".join(f"{k}={format_param(v)}" for k, v in baseline_params(name).items())
            except RsobenchError as exc:
                task, params = "?", f"(unavailable: {exc})"
            rows.append((name, f"{task:<8}  {params}".rstrip()))
    width = max((len(name) for name, _ in rows), default=0)
    for name, text in rows:
        print(f"{name:<{width}}  {text}".rstrip())
    return 0


def _info(args) -> int:
    from .dataset.verify import dataset_card

    print(dataset_card(args.path))
    return 0


def _export(args) -> int:
    from .dataset.export import export

    result = export(args.path, args.format, args.out, images=args.images, condition=args.condition,
                    bit_depth=args.bit_depth, progress=not args.no_progress)
    counts = ", ".join(f"{split} {n}" for split, n in result.counts.items())
    print(f"{result.format} export ({result.label}, {result.bit_depth}-bit PNG; {counts}): {result.folder}")
    if result.clipped_pixels:
        print(f"  {result.clipped_pixels} pixels above 1.0 (full scale) were clipped in the PNGs")
    return 0


def add_recovery_options(parser: argparse.ArgumentParser, verb: str) -> None:
    """``--recovery``, ``--recovery-param`` and ``--recovery-checkpoint`` (read by :func:`recovery_params`)."""
    parser.add_argument("--recovery", default="none",
                        help=f"pose methods: the recovery method whose output they {verb} (none: the degraded images; "
                             "clean: the clean renders, an oracle that bounds what recovery can give)")
    parser.add_argument("--recovery-param", action="append", default=[], metavar="KEY=VALUE",
                        help="parameter of the --recovery method (repeatable)")
    parser.add_argument("--recovery-checkpoint", default=None,
                        help="checkpoint of a learned --recovery method (unet, gk-unet)")


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(
        prog="rsobench", formatter_class=fmt,
        description="Dataset generator and benchmark for images and poses of resident space objects.")
    parser.add_argument("--version", action="version", version=f"rsobench {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    gen = sub.add_parser("generate", formatter_class=fmt, help="render a dataset from a spec",
                         description="Render a dataset from a spec into OUT/<name>-<version>; "
                                     "re-running resumes where a run stopped.")
    gen.add_argument("--spec", default=DEFAULT_SPEC,
                     help="spec TOML file, or the name of a shipped spec (rsobench list specs)")
    gen.add_argument("--out", default="data", help="parent folder of datasets")
    gen.add_argument("--workers", type=int, default=1,
                     help="worker processes of the local dask cluster (each keeps one Blender scene)")
    gen.add_argument("--scheduler", default=None, help="address of an existing dask scheduler (tcp://host:port)")
    gen.add_argument("--chunk-size", type=int, default=None, help="frames per task (default: automatic)")
    gen.add_argument("--archive", default=None, metavar="DIR",
                     help="a render archive (blocks of clean renders that can be committed): restore the renders "
                          "it holds first, pack every complete block into it as it completes")
    gen.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    gen.set_defaults(run=_generate)

    ver = sub.add_parser("verify", formatter_class=fmt, help="re-hash a dataset against its manifest",
                         description="Re-hash every file against the manifest and check the index; "
                                     "exit 1 listing what is wrong.")
    ver.add_argument("path", help="dataset folder")
    ver.set_defaults(run=_verify)

    lst = sub.add_parser("list", formatter_class=fmt, help="list the shipped specs or the methods",
                         description="specs: each shipped spec's name and description; methods: each "
                                     "method's name, task and default parameters (key=value).")
    lst.add_argument("what", choices=["specs", "methods"], help="what to list")
    lst.set_defaults(run=_list)

    info = sub.add_parser("info", formatter_class=fmt, help="print a short dataset card")
    info.add_argument("path", help="dataset folder")
    info.set_defaults(run=_info)

    ev = sub.add_parser("evaluate", formatter_class=fmt, help="score a recovery or pose method on a dataset split",
                        description="Run a recovery method on a split's degraded images (scored against the "
                                    "clean images), or a pose method on a recovery method's output (scored "
                                    "against the rotation labels); write per-sample results and a record.")
    ev.add_argument("method", help="recovery: none, arnoldi-tikhonov, hgmres, gk-tikhonov, unet, gk-unet; "
                                   "pose: resnet18-svd, resnet50-svd, nearest-train, random; a registered name, "
                                   "or module:Class (rsobench list methods)")
    ev.add_argument("--dataset", required=True, help="dataset folder")
    ev.add_argument("--split", default="test", choices=["train", "val", "test"], help="split to score")
    ev.add_argument("--condition", default=None, help="degradation condition (default: the dataset's first)")
    ev.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="method parameter over the baseline's defaults (repeatable), e.g. iterations=10")
    ev.add_argument("--checkpoint", default=None,
                    help="learned methods: a checkpoint of rsobench train (default: the best one of the preset "
                         "under checkpoints/<dataset>/<condition>/)")
    add_recovery_options(ev, "see")
    ev.add_argument("--noise", default="estimated", choices=["estimated", "oracle"],
                    help="noise figure recovery methods get: estimated from the degraded frame and the sensor "
                         "model, or the true one (an oracle)")
    ev.add_argument("--kernel", default="epsf", choices=["epsf", "effective"],
                    help="deconvolution kernel: the condition's ePSF, or the ePSF with the halo (an oracle)")
    ev.add_argument("--out", default="results", help="results folder (records and the restored-image store)")
    ev.add_argument("--batch-size", type=int, default=8, help="images per restore call")
    ev.add_argument("--workers", type=int, default=1,
                    help="1: recover in this process; more: on a dask LocalCluster of that many worker processes "
                         "(same per-sample results)")
    ev.add_argument("--scheduler", default=None,
                    help="address of an existing dask scheduler (tcp://host:port) to recover on; its workers "
                         "must see the dataset and --out at the same paths")
    ev.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    ev.set_defaults(run=_evaluate)

    sc = sub.add_parser("score", formatter_class=fmt, help="score a file of predictions made outside rsobench",
                        description="Check a file of pose predictions (CSV or Parquet of sample_id with r00..r22, "
                                    "qw..qz or euler_x..euler_z; or a SPEED+ JSON label file) or a folder of "
                                    "restored images (<sample_id>.npy/.fits/16-bit .png, or images.npy with "
                                    "sample_ids.npy) against a split, and write the record and per-sample table "
                                    "that evaluate writes (method.kind = submitted).")
    sc.add_argument("predictions", help="the predictions file (pose) or folder (recovery)")
    sc.add_argument("--dataset", required=True, help="dataset folder")
    sc.add_argument("--task", required=True, choices=["pose", "recovery"], help="what the predictions are")
    sc.add_argument("--split", default="test", choices=["train", "val", "test"], help="split they are for")
    sc.add_argument("--condition", default=None, help="degradation condition (default: the dataset's first)")
    sc.add_argument("--label", default="submitted", help="the row's name in records and tables")
    sc.add_argument("--allow-missing", action="store_true",
                    help="score a file without some of the split's samples (each one a failed row)")
    sc.add_argument("--out", default="results", help="results folder")
    sc.set_defaults(run=_score)

    tr = sub.add_parser("train", formatter_class=fmt,
                        help="train a learned method (unet, gk-unet, resnet18-svd, resnet50-svd)",
                        description="Train unet (on degraded images), gk-unet (on GK-Tikhonov restorations) or a "
                                    "pose method (on the output of --recovery) on a dataset's train split, "
                                    "selecting on val; the same command resumes a run that was stopped.")
    tr.add_argument("method", choices=["unet", "gk-unet", "resnet18-svd", "resnet50-svd"], help="the learned method")
    tr.add_argument("--dataset", required=True, help="dataset folder")
    tr.add_argument("--condition", default=None, help="degradation condition (default: the dataset's first)")
    tr.add_argument("--epochs", type=int, default=None, help="epochs (default: the preset's)")
    tr.add_argument("--batch-size", type=int, default=None, help="images per step (default: the preset's)")
    tr.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="preset=..., or any setting of baselines/<method>.toml (repeatable), e.g. rotation=6d")
    tr.add_argument("--out", default="checkpoints", help="checkpoint folder")
    tr.add_argument("--device", default="auto", help="auto, cpu or cuda")
    tr.add_argument("--seed", type=int, default=0, help="seed of the weights, batch order and augmentation")
    add_recovery_options(tr, "learn from")
    tr.add_argument("--noise", default="estimated", choices=["estimated", "oracle"],
                    help="the noise figure of the recovery that makes the inputs (evaluate with the same); "
                         "gk-unet takes its GK-Tikhonov input's parameters from --recovery-param")
    tr.add_argument("--results", default="results",
                    help="results folder whose restored-image store gives gk-unet and the pose methods their inputs")
    tr.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    tr.set_defaults(run=_train)

    rs = sub.add_parser("restore", formatter_class=fmt, help="restore your own frames with a recovery method",
                        description="Put FITS, PNG or TIFF frames on the photometric scale (1.0 = SATURATE), "
                                    "estimate their noise, restore a region of interest with a recovery method "
                                    "and the ePSF, and write OUT/<frame file name>.<label>.fits (with "
                                    "provenance) and .png (input | restored).")
    add_frame_options(rs)
    rs.add_argument("--method", required=True, help="a recovery method (rsobench list methods) or module:Class")
    rs.add_argument("--checkpoint", default=None, help="learned methods: a checkpoint of rsobench train")
    rs.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="method parameter over the baseline's defaults (repeatable)")
    rs.add_argument("--out", required=True, help="output folder")
    rs.set_defaults(run=_restore)

    po = sub.add_parser("pose", formatter_class=fmt, help="estimate the rotation of the object in your own frames",
                        description="Restore each frame with --recovery (as restore does), predict the rotation "
                                    "with a pose method, print and write R (body to camera, row-major), q (qw, qx, "
                                    "qy, qz, qw >= 0) and the dataset's Euler angles per frame as JSON.")
    add_frame_options(po)
    po.add_argument("--method", default="resnet18-svd", help="a pose method that needs no training images")
    po.add_argument("--checkpoint", default=None, help="learned methods: a checkpoint of rsobench train")
    po.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="pose method parameter (repeatable)")
    add_recovery_options(po, "see")
    po.add_argument("--out", required=True, help="JSON file to write")
    po.set_defaults(run=_pose)

    lb = sub.add_parser("leaderboard", formatter_class=fmt, help="tables and plots from evaluation records",
                        description="Write Markdown, CSV and LaTeX tables, box plots and best/worst "
                                    "examples from the records under --results.")
    lb.add_argument("--results", default="results", help="folder of records written by evaluate")
    lb.add_argument("--out", default="leaderboard", help="folder for tables, plots and copied records")
    lb.set_defaults(run=_leaderboard)

    si = sub.add_parser("site", formatter_class=fmt, help="a static leaderboard site built from the boards",
                        description="Write a self-contained web site (no server, no network) of every board under "
                                    "--results: sortable tables, figures, dataset cards, one page per entry with "
                                    "its provenance and per-image results, the studies' reports, how to submit.")
    si.add_argument("--results", default="leaderboard", help="folder of boards (records/ folders)")
    si.add_argument("--out", default="site", help="the site's folder (replaced whole)")
    si.set_defaults(run=_site)

    st = sub.add_parser("study", formatter_class=fmt, help="run a study (a declared list of stages) in sittings",
                        description="A study is a named list of stages (dataset, train, restore, evaluate, table, "
                                    "report). A stage is done when its outputs are in the study's board folder "
                                    "(committed for the shipped studies); big intermediates live in the cache and "
                                    "are regenerated when a pending stage needs them. 'list' the studies, 'plan' "
                                    "one (done / pending, sizes, estimates), 'run' it, or rebuild its 'tables' "
                                    "from the board's records alone (see docs/studies.md).")
    st.add_argument("action", choices=["list", "plan", "run", "tables"],
                    help="list the studies, show one's plan, run it, or rebuild its tables and report")
    st.add_argument("name", nargs="?", default=None, help="the study (rsobench study list)")
    st.add_argument("--until", default=None, metavar="DURATION",
                    help="stop at a stage boundary before this much time has passed (2h30m, 90m, 45s): no stage "
                         "starts whose estimate says it cannot finish; exits 0")
    st.add_argument("--board", default=None, help="where the study's outputs go (default: its folder under "
                                                  "leaderboard/, see 'list')")
    st.add_argument("--cache", default=None, help="big intermediates (default: $RSOBENCH_CACHE, else "
                                                  "~/.cache/rsobench)")
    st.add_argument("--seeds", nargs="+", type=int, default=None, help="the seeds of learned rows (default: "
                                                                       "the study's)")
    st.add_argument("--device", default="auto", help="auto, cpu or cuda")
    st.add_argument("--no-progress", action="store_true", help="hide progress bars")
    st.set_defaults(run=_study)

    rp = sub.add_parser("reproduce", formatter_class=fmt,
                        help="run the paper's study under its protocol and a valid one, and write the findings",
                        description="Render the paper's 24^3 Euler grid (iss-paper-random: the paper's random split; "
                                    "iss-paper: grouped), score every recovery row, train and score the pose recipe "
                                    "on each recovery variant and the clean oracle for every seed, nearest-train, "
                                    "the representation ablation and a learning curve, then write the tables and "
                                    "REPORT.md (which of the paper's claims survive). Prints its plan first; a "
                                    "study of the stage engine: the same command resumes from the board's records "
                                    "after Ctrl-C, --until or on a new machine (see docs/reproduce.md).")
    rp.add_argument("--protocol", default="both", choices=["paper", "rsobench", "both"],
                    help="paper: random split, GK(3), true noise; rsobench: grouped split, estimated noise")
    rp.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 of every learned pose row")
    rp.add_argument("--device", default="auto", help="auto, cpu or cuda (cuda also runs the paper's U-Net preset)")
    rp.add_argument("--grid", type=int, default=24, help="Euler steps per axis (the paper's 24; 12: the quick path)")
    rp.add_argument("--cache", default=None, help="datasets, restored images and training runs (default: "
                                                  "$RSOBENCH_CACHE, else ~/.cache/rsobench)")
    rp.add_argument("--out", default=None, help="the board: records, tables, figures and REPORT.md (default: "
                                                "leaderboard/paper, or leaderboard/paper-grid<N> on a reduced grid)")
    rp.add_argument("--until", default=None, metavar="DURATION",
                    help="stop at a stage boundary before this much time has passed (2h30m, 90m, 45s)")
    rp.add_argument("--plan", action="store_true", help="print the plan (stages, done, estimates) and stop")
    rp.add_argument("--tables", action="store_true", help="rebuild the tables and REPORT.md from the board's "
                                                           "records alone, running nothing else")
    rp.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    rp.set_defaults(run=_reproduce)

    pre = sub.add_parser("preview", formatter_class=fmt, help="write a PNG grid of clean and degraded pairs")
    pre.add_argument("path", help="dataset folder")
    pre.add_argument("--out", default="preview.png", help="PNG file to write")
    pre.add_argument("--condition", default=None, help="only this degradation condition (default: all)")
    pre.add_argument("--count", type=int, default=8, help="number of samples")
    pre.add_argument("--split", default=None, choices=["train", "val", "test"], help="only this split")
    pre.set_defaults(run=_preview)

    exp = sub.add_parser("export", formatter_class=fmt, help="export a dataset to the BOP or SPEED+ format",
                         description="Write a dataset's poses, camera and images (PNG) as BOP (with the mesh in "
                                     "mm) or SPEED+ into OUT/<dataset>-<format>; re-running rewrites every file.")
    exp.add_argument("path", help="dataset folder")
    exp.add_argument("--format", required=True, help="bop or speedplus")
    exp.add_argument("--out", required=True, help="parent folder of the export (outside the dataset)")
    exp.add_argument("--images", default="degraded", help="degraded (one condition's) or clean")
    exp.add_argument("--condition", default=None, help="condition of --images degraded (default: the dataset's first)")
    exp.add_argument("--bit-depth", type=int, default=None, help="PNG bits, 8 or 16 (default: bop 16, speedplus 8)")
    exp.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    exp.set_defaults(run=_export)

    psf = sub.add_parser("psf", formatter_class=fmt, help="simulate star frames; build an ePSF from star frames")
    psf_sub = psf.add_subparsers(dest="psf_command", required=True, metavar="COMMAND")
    sim = psf_sub.add_parser("simulate", formatter_class=fmt, help="write simulated star frames (FITS)",
                             description="Write simulated long-exposure star frames as FITS, from a spec's "
                                         "telescope and a condition's [stars] table.")
    sim.add_argument("--out", required=True, help="folder for the FITS frames")
    sim.add_argument("--spec", default=DEFAULT_SPEC, help="spec TOML file or shipped spec name")
    sim.add_argument("--condition", default=None, help="condition whose star field to use (default: the first)")
    sim.add_argument("--no-progress", action="store_true", help="hide progress bars")
    sim.set_defaults(run=_psf_simulate)
    bld = psf_sub.add_parser("build", formatter_class=fmt, help="build an ePSF (Anderson's method) from star frames",
                             description="Detect, select and cut out bright isolated unsaturated stars and "
                                         "build an effective PSF with photutils' EPSFBuilder.")
    bld.add_argument("frames", nargs="+", help="star frames (FITS), real or simulated")
    bld.add_argument("--out", required=True, help="ePSF FITS to write (kernel in the primary HDU)")
    bld.add_argument("--oversampling", type=int, default=2, help="ePSF oversampling")
    bld.add_argument("--kernel-px", type=int, default=25, help="kernel size in pixels (odd)")
    bld.add_argument("--max-iters", type=int, default=10, help="EPSFBuilder iterations")
    bld.add_argument("--preview", default=None, help="PNG preview (default: OUT with .png)")
    bld.add_argument("--no-progress", action="store_true", help="hide progress bars")
    bld.set_defaults(run=_psf_build)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rsobench`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except RsobenchError as exc:
        print(f"rsobench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rsobench: interrupted; finished work is kept, re-run the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
