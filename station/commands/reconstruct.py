"""`botanybot reconstruct`: train Gaussian splats from a capture; `botanybot render-splats`:
render a view of a splat file with a capture's camera."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    r = sub.add_parser("reconstruct", help="train Gaussian splats (3DGS + alpha loss) from a "
                       "capture directory; writes splats.ply and metrics.json")
    r.add_argument("capture", type=Path, help="capture directory (transforms.json, images/, "
                   "masks/)")
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument("--iterations", type=int, default=None)
    r.add_argument("--backend", choices=("auto", "cpu", "gsplat"), default="auto")
    r.add_argument("--downscale", type=int, default=None,
                   help="train at 1/N of the capture resolution (default 1: its own)")
    r.add_argument("--alpha-weight", type=float, default=None,
                   help="weight of the alpha loss (0 turns it off)")
    r.add_argument("--sh-degree", type=int, default=None)
    r.add_argument("--seed", type=int, default=None)
    r.add_argument("--time-limit", type=float, default=None,
                   help="stop training after this many seconds of wall time (0: no limit, "
                        "as in `bench reconstruction`; default: no limit)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_reconstruct)

    v = sub.add_parser("render-splats", help="render a splat PLY with one camera of a capture")
    v.add_argument("ply", type=Path)
    v.add_argument("capture", type=Path, help="capture directory whose camera to use")
    v.add_argument("--frame", type=int, default=0, help="frame index in transforms.json")
    v.add_argument("--downscale", type=int, default=1)
    v.add_argument("--out", type=Path, required=True, help="PNG to write")
    v.set_defaults(func=_render)


def time_limit(seconds: float | None) -> float | None:
    """The trainer's wall-time limit: 0 means none, as it does for the benchmark (a limit of 0 s
    would stop training after its first step and still write splats)."""
    if seconds is None or seconds == 0:
        return None
    if not seconds > 0:
        raise ValueError(f"--time-limit must be > 0 s (or 0 for no limit), got {seconds}")
    return float(seconds)


def _reconstruct(args) -> int:
    from reconstruction.splats.train import reconstruct

    opts = {k: getattr(args, a) for k, a in (
        ("iterations", "iterations"), ("backend", "backend"), ("downscale", "downscale"),
        ("alpha_weight", "alpha_weight"), ("sh_degree", "sh_degree"), ("seed", "seed"))
        if getattr(args, a) is not None}
    if args.iterations is not None and args.iterations < 1:
        raise ValueError(f"--iterations must be ≥ 1, got {args.iterations}")
    try:
        m = reconstruct(args.capture, args.out, opts, progress=not args.quiet,
                        time_limit_s=time_limit(args.time_limit))
    except FileExistsError as e:  # never replace splats silently; say so as a usage error
        raise ValueError(str(e)) from e
    h = m["heldout"]
    print(f"{m['gaussians']} Gaussians after {m['iterations']} iterations at "
          f"{m['resolution'][0]}×{m['resolution'][1]} in {m['wall_seconds']:.0f} s")
    print(f"held-out ({h['views']} views): in-mask PSNR {h['psnr_in_mask']:.2f} dB, "
          f"SSIM {h['ssim_in_mask']:.3f}, alpha IoU {h['alpha_iou']:.3f}, "
          f"floater mass {h['floater_mass']:.4f}")
    print(f"wrote {m['splats']} and {args.out / 'metrics.json'}")
    return 0


def _render(args) -> int:
    import cv2
    import numpy as np

    from reconstruction.dataset import read_dataset
    from reconstruction.splats.data import frame_to_view
    from reconstruction.splats.ply import read_ply
    from reconstruction.splats.render import render_view

    if args.out.exists():
        raise ValueError(f"{args.out} exists; refusing to overwrite it")
    model = read_ply(args.ply)
    ds = read_dataset(args.capture)
    if not 0 <= args.frame < len(ds):
        raise ValueError(f"--frame {args.frame}: the capture has frames 0…{len(ds) - 1}")
    v = frame_to_view(ds.frames[args.frame], args.downscale)
    import torch

    with torch.no_grad():
        rgb, _, _ = render_view(model, v.viewmat, v.K, v.width, v.height,
                                sh_degree=model.sh_degree, background=torch.ones(3))
    img = (rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
    if not cv2.imwrite(str(args.out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise ValueError(f"could not write {args.out}")
    print(f"rendered {len(model)} splats with frame {args.frame} ({v.name}) → {args.out}")
    return 0
