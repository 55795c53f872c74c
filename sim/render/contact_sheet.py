"""Tile many renders into one labelled RGB image, to eyeball a scan in a single PNG."""

from __future__ import annotations

import cv2
import numpy as np

_LABEL_H = 16
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _as_rgb(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:  # float images in [0, 1], or depth/id maps: normalise for display
        f = a.astype(np.float64)
        good = np.isfinite(f)
        lo, hi = (f[good].min(), f[good].max()) if good.any() else (0.0, 1.0)
        if lo >= 0 and hi <= 1:
            lo, hi = 0.0, 1.0
        a = np.where(good, (f - lo) / max(hi - lo, 1e-12) * 255, 0).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"contact_sheet: cannot show an image of shape {a.shape}")
    return a[..., :3]


def contact_sheet(images: list[np.ndarray], labels: list[str], columns: int,
                  max_width: int = 1600) -> np.ndarray:
    """A grid of ``images`` (RGB, grey or float maps), ``columns`` wide, each labelled below.

    Cells share the width ``max_width // columns`` (images are only shrunk, never enlarged
    beyond the widest one) and the height of the tallest scaled image.
    """
    if len(images) != len(labels):
        raise ValueError(f"{len(images)} images but {len(labels)} labels")
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    if columns < 1 or max_width < columns:
        raise ValueError(f"bad layout: columns={columns}, max_width={max_width}")
    imgs = [_as_rgb(i) for i in images]
    cols = min(columns, len(imgs))
    cell_w = min(max_width // cols, max(i.shape[1] for i in imgs))
    scaled = []
    for i in imgs:
        s = cell_w / i.shape[1]
        h = max(1, round(i.shape[0] * s))
        interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
        scaled.append(cv2.resize(i, (cell_w, h), interpolation=interp))
    cell_h = max(i.shape[0] for i in scaled) + _LABEL_H
    rows = -(-len(imgs) // cols)
    sheet = np.full((rows * cell_h, cols * cell_w, 3), 255, np.uint8)
    for k, (img, label) in enumerate(zip(scaled, labels, strict=True)):
        r, c = divmod(k, cols)
        y, x = r * cell_h, c * cell_w
        sheet[y:y + img.shape[0], x:x + cell_w] = img
        text = str(label)
        while text and cv2.getTextSize(text, _FONT, 0.4, 1)[0][0] > cell_w - 4:
            text = text[:-1]
        cv2.putText(sheet, text, (x + 2, y + cell_h - 4), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return sheet
