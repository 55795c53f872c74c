"""`botanybot dataset`: check a capture dataset, import one from nerfstudio or COLMAP."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    d = sub.add_parser("dataset", help="check or import capture datasets (nerfstudio layout)")
    dsub = d.add_subparsers(dest="dataset_command", required=True)
    ck = dsub.add_parser("check", help="validate a dataset: schema, poses, images and masks")
    ck.add_argument("dir", type=Path)
    ck.set_defaults(func=_check)
    im = dsub.add_parser("import", help="convert a nerfstudio or COLMAP text dataset to ours")
    isub = im.add_subparsers(dest="format", required=True)
    ns = isub.add_parser("nerfstudio", help="a nerfstudio dataset folder (transforms.json)")
    ns.add_argument("src", type=Path)
    ns.add_argument("--out", type=Path, required=True)
    ns.set_defaults(func=_import_nerfstudio)
    cm = isub.add_parser("colmap", help="a COLMAP text model (cameras.txt, images.txt)")
    cm.add_argument("src", type=Path,
                    help="the model folder, or a project folder holding sparse/ or sparse/0/")
    cm.add_argument("--images", type=Path, default=None,
                    help="image folder (default: images/ beside sparse/)")
    cm.add_argument("--masks", type=Path, default=None, help="masks named like the images")
    cm.add_argument("--scale", type=float, default=1.0, help="metres per COLMAP unit")
    cm.add_argument("--out", type=Path, required=True)
    cm.set_defaults(func=_import_colmap)


def _check(args) -> int:
    import json

    from reconstruction.dataset import validate_dataset

    problems = validate_dataset(args.dir)
    if problems:
        for p in problems:
            print(f"{args.dir}: {p}")
        print(f"{args.dir}: {len(problems)} problem(s)")
        return 1
    n = len(json.loads((args.dir / "transforms.json").read_text())["frames"])
    print(f"{args.dir}: ok, {n} frames")
    return 0


def _written(ds, out: Path) -> int:
    print(f"{len(ds)} frames written to {out}")
    return 0


def _import_nerfstudio(args) -> int:
    from reconstruction.dataset import import_nerfstudio

    try:
        return _written(import_nerfstudio(args.src, args.out), args.out)
    except FileExistsError as e:
        raise ValueError(str(e)) from e


def colmap_layout(src: Path, images: Path | None) -> tuple[Path, Path]:
    """(model folder, images folder) for a COLMAP model or project folder."""
    for model in (src, src / "sparse" / "0", src / "sparse"):
        if (model / "cameras.txt").is_file() and (model / "images.txt").is_file():
            break
    else:
        raise FileNotFoundError(f"{src}: no cameras.txt and images.txt here or in sparse/, "
                                f"sparse/0/ (a COLMAP text model; export binary ones with "
                                f"`colmap model_converter --output_type TXT`)")
    if images is None:
        root = src if model != src else src.parent
        images = root / "images"
    return model, images


def _import_colmap(args) -> int:
    from reconstruction.dataset import import_colmap_text, write_dataset

    model, images = colmap_layout(args.src, args.images)
    ds = import_colmap_text(model, images, masks_dir=args.masks, scale=args.scale)
    try:
        write_dataset(ds, args.out)
    except FileExistsError as e:
        raise ValueError(str(e)) from e
    return _written(ds, args.out)
