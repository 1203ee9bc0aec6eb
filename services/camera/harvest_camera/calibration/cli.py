"""``harvest calibrate hand-eye | intrinsics``.

``hand-eye --sim`` runs the whole procedure in the MuJoCo cell (board textured on a plane, the arm through a
set of poses, ChArUco detection, ``cv2.calibrateHandEye`` with every method, residuals reported) and, with
``--write FILE.toml``, writes the best solution into the localiser config. ``intrinsics --folder DIR``
calibrates from images of the board and writes ``DIR/intrinsics.json`` (the folder backend's format).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)


def _board_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--squares", default="7x5", help="board squares COLSxROWS (default 7x5)")
    p.add_argument("--square-m", type=float, default=0.04, help="square side in metres (default 0.04)")
    p.add_argument("--marker-m", type=float, default=0.03, help="marker side in metres (default 0.03)")
    p.add_argument("--dictionary", default="DICT_5X5_100")


def _spec(args):
    from .board import CharucoSpec

    sx, sy = (int(v) for v in args.squares.lower().split("x"))
    return CharucoSpec(sx, sy, args.square_m, args.marker_m, args.dictionary)


def _hand_eye(args) -> int:
    from .handeye import METHODS
    from .sim import PosePlan, SimCalibration, calibrate_in_sim
    from .views import FolderCalibration, calibrate_from_folder
    from .writeback import write_hand_eye

    if not args.sim and not args.views:
        print(
            "harvest calibrate hand-eye: give --sim (the MuJoCo cell) or --views DIR (recorded images + hand "
            "poses, docs/camera.md); driving the real arm through the poses is not automated yet",
            file=sys.stderr,
        )
        return 2
    methods = tuple(args.methods.split(",")) if args.methods else METHODS
    t0 = time.monotonic()
    result: FolderCalibration | SimCalibration
    errors: dict[str, tuple[float, float]] = {}
    if args.views:
        result = calibrate_from_folder(args.views, _spec(args), methods)
        source = f"--views {args.views}"
    else:
        result = calibrate_in_sim(
            PosePlan(n_poses=args.poses, seed=args.seed), _spec(args), methods, save_views=args.save_views
        )
        errors = result.errors()
        source = "--sim"
    elapsed = time.monotonic() - t0
    rows = []
    for s in result.solutions:
        row = {"method": s.method, "residual_mm": round(s.residual_mm, 3), "residual_deg": round(s.residual_deg, 4)}
        if s.method in errors:
            row["error_mm"], row["error_deg"] = (round(v, 4 if i else 3) for i, v in enumerate(errors[s.method]))
        rows.append(row)
    print(
        f"{result.views_used} views used ({len(result.views_skipped)} skipped), board reprojection "
        f"{result.reprojection_px:.3f} px RMS, {elapsed:.1f} s"
    )
    head = f"{'method':<11} {'residual mm':>11} {'residual deg':>12}"
    print(head + (f" {'vs sim mm':>9} {'vs sim deg':>10}" if errors else ""))
    for r in rows:
        line = f"{r['method']:<11} {r['residual_mm']:>11.3f} {r['residual_deg']:>12.4f}"
        if "error_mm" in r:
            line += f" {r['error_mm']:>9.3f} {r['error_deg']:>10.4f}"
        print(line)
    best = result.best
    print("best:", best.method, "t_hand_camera =", best.t_hand_camera.round(6).tolist())
    if args.write:
        note = (
            f"harvest calibrate hand-eye {source} {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}: "
            f"{best.method}, {result.views_used} views, residual {best.residual_mm:.3f} mm / "
            f"{best.residual_deg:.4f} deg"
        )
        write_hand_eye(args.write, best.t_hand_camera, note)
        print(f"wrote [localiser.localisation.hand_eye] into {args.write}")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "views_used": result.views_used,
                    "skipped": result.views_skipped,
                    "methods": rows,
                    "best": best.method,
                    "t_hand_camera": best.t_hand_camera.tolist(),
                },
                indent=2,
            )
            + "\n"
        )
    return 0


def _intrinsics(args) -> int:
    import cv2

    from ..folder import read_intrinsics  # noqa: F401  (the format written below)
    from .intrinsics import calibrate_intrinsics

    folder = Path(args.folder)
    paths = sorted(p for p in folder.glob(args.glob) if p.is_file())
    images = [img for img in (cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths) if img is not None]
    res = calibrate_intrinsics(images, _spec(args))
    i = res.intrinsics
    print(f"{res.views_used} of {len(images)} images used, RMS {res.rms_px:.3f} px")
    print(f"fx {i.fx:.2f} fy {i.fy:.2f} cx {i.cx:.2f} cy {i.cy:.2f} distortion {[round(c, 5) for c in i.distortion]}")
    out = Path(args.out) if args.out else folder / "intrinsics.json"
    meta = {k: getattr(i, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}
    meta.update(distortion_model=i.distortion_model, distortion=list(i.distortion), rms_px=res.rms_px)
    out.write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="hand-eye and intrinsics calibration with a ChArUco board")
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    he = kinds.add_parser("hand-eye", help="t_hand_camera from views of a ChArUco board (cv2.calibrateHandEye)")
    he.add_argument("--sim", action="store_true", help="in the MuJoCo cell (board textured on a plane)")
    he.add_argument("--poses", type=int, default=15, help="arm poses to try (unreachable ones are skipped)")
    he.add_argument("--seed", type=int, default=0, help="seed of the pose set")
    he.add_argument("--methods", help="comma-separated subset of tsai,park,horaud,andreff,daniilidis")
    he.add_argument("--write", metavar="FILE.toml", help="write the best solution into this localiser config")
    he.add_argument("--json", metavar="FILE.json", help="also write the per-method table as JSON")
    he.add_argument("--views", metavar="DIR", help="recorded views: view_<i>.png + view_<i>.json + intrinsics.json")
    he.add_argument("--save-views", metavar="DIR", help="with --sim: save the views in the --views layout")
    _board_args(he)
    he.set_defaults(func=_hand_eye)
    it = kinds.add_parser("intrinsics", help="camera matrix + distortion from images of a ChArUco board")
    it.add_argument("--folder", required=True, help="folder of board images")
    it.add_argument("--glob", default="*.png", help="image pattern in the folder (default *.png)")
    it.add_argument("--out", help="output JSON (default FOLDER/intrinsics.json)")
    _board_args(it)
    it.set_defaults(func=_intrinsics)
    logging.getLogger("harvest_camera").setLevel(logging.INFO)
