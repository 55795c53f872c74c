"""Plant masks for reconstruction: which pixels of a scan image are the potted plant.

A mask keeps the plant, its soil and its pot, and drops the lightbox, the turntable, the
turntable's ArUco markers and the marker stuck on the pot.  Every masker implements
:class:`Masker` (``mask(image_rgb, context) -> bool H×W``).

* :class:`LightboxMasker` (the default) needs no weights: colour thresholds (plants, terracotta
  and soil are saturated; the lightbox and turntable are not), ArUco quads cut out, optionally an
  empty-lightbox :class:`BackgroundModel` (per eye, per stop) to find dark or pale plant parts,
  then GrabCut (optional), morphology and connected components attached to the main blob.
* :class:`Sam2Masker` wraps SAM 2 with weights from a local path only (never a download).
"""

from __future__ import annotations

import abc
import importlib
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np


class MaskingError(RuntimeError):
    """A masker cannot run (missing weights, missing package, bad input)."""


@dataclass
class MaskContext:
    """What a masker may know about an image besides its pixels (all optional)."""

    eye: str | None = None  # camera / eye name, e.g. "zed-lower/left"
    stop: int | None = None  # turntable stop index of the scan
    background: np.ndarray | None = None  # an empty-lightbox image of this very view (RGB)
    prompt_points: np.ndarray | None = None  # (N, 2) pixel points on the plant (for SAM 2)
    prompt_box: tuple[float, float, float, float] | None = None  # x0, y0, x1, y1 (for SAM 2)


class Masker(abc.ABC):
    """Image → plant mask."""

    @abc.abstractmethod
    def mask(self, image_rgb: np.ndarray, context: MaskContext | None = None) -> np.ndarray:
        """Bool H×W: True on plant, soil and pot pixels."""


def _check_image(image_rgb: np.ndarray) -> np.ndarray:
    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise MaskingError(f"expected an H×W×3 uint8 RGB image, got {img.shape} {img.dtype}")
    return img


# ---- background model ---------------------------------------------------------------------


class BackgroundModel:
    """Empty-lightbox captures (turntable and markers in place, no plant).

    Looked up most specific first: (eye, stop), then (eye, any stop), then (any eye, any stop).
    Per-stop captures also cancel the turntable markers, which turn with the stops.
    """

    def __init__(self) -> None:
        self._images: dict[tuple[str | None, int | None], np.ndarray] = {}

    def add(self, image_rgb: np.ndarray, eye: str | None = None, stop: int | None = None) -> None:
        self._images[(eye, None if stop is None else int(stop))] = _check_image(image_rgb)

    def lookup(self, eye: str | None, stop: int | None) -> np.ndarray | None:
        for key in ((eye, stop), (eye, None), (None, None)):
            if key in self._images:
                return self._images[key]
        return None

    def __len__(self) -> int:
        return len(self._images)


# ---- the default masker -------------------------------------------------------------------


@dataclass
class LightboxParams:
    sat_min: int = 45  # HSV saturation (0-255) above which a pixel is coloured
    chroma_min: int = 14  # max-min of RGB: keeps dark noisy pixels from looking saturated
    dark_max: int = 70  # HSV value below which an achromatic pixel is "dark" (black pot, shade)
    attach_dark: bool = True  # keep dark components touching the coloured plant (black pots)
    ring_px: int = 3  # ... unless the ring this wide around them is mostly marker white
    white_min: int = 170
    ring_white_frac: float = 0.25
    bg_diff: int = 28  # colour distance from the empty-lightbox image that means "changed"
    shadow_ratio: float = 0.55  # darker than background by at most this ratio, grey: a shadow
    marker_dictionary: str = "DICT_4X4_50"
    marker_dilate_px: int = 1
    grabcut: bool = False  # refine the border band with GrabCut (slower; see report)
    grabcut_iters: int = 2
    close_px: int = 0  # morphological closing kernel (0: none)
    fill_holes_px: int = 0  # fill enclosed holes up to this many pixels (0: none)
    min_component_px: int = 3  # drop specks smaller than this
    attach_px: int = 40  # keep components within this distance of the main blob ...
    keep_frac: float = 0.05  # ... or at least this fraction of its size


@dataclass
class LightboxMasker(Masker):
    """Colour + (optional) empty-lightbox model + ArUco cut-out + morphology."""

    background: BackgroundModel | None = None
    params: LightboxParams = field(default_factory=LightboxParams)

    def __post_init__(self) -> None:
        d = getattr(cv2.aruco, self.params.marker_dictionary, None)
        if d is None:
            raise MaskingError(f"unknown ArUco dictionary {self.params.marker_dictionary!r}")
        self._detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(d), cv2.aruco.DetectorParameters()
        )

    # -- pieces (public so they can be inspected and tested) --
    def marker_mask(self, image_rgb: np.ndarray) -> np.ndarray:
        """Pixels inside detected ArUco markers (the pot marker and the turntable's)."""
        return self._markers(image_rgb)[0]

    def _markers(self, image_rgb: np.ndarray) -> tuple[np.ndarray, float]:
        """(:meth:`marker_mask`, the largest detected marker's area in pixels; 0 if none)."""
        gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
        corners, found, _ = self._detector.detectMarkers(gray)
        out = np.zeros(gray.shape, np.uint8)
        biggest = 0.0
        if found is not None:
            for c in corners:
                quad = c.reshape(4, 2).astype(np.float32)
                cv2.fillConvexPoly(out, np.round(quad).astype(np.int32), 1)
                biggest = max(biggest, float(cv2.contourArea(quad)))
            r = self.params.marker_dilate_px
            if r > 0:
                out = cv2.dilate(out, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        return out.astype(bool), biggest

    def colour_mask(self, image_rgb: np.ndarray) -> np.ndarray:
        """Saturated pixels: leaves (green, red, variegated), terracotta, brown soil."""
        p = self.params
        hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)
        chroma = image_rgb.max(axis=2).astype(np.int16) - image_rgb.min(axis=2)
        return (hsv[..., 1] >= p.sat_min) & (chroma >= p.chroma_min)

    def background_mask(self, image_rgb: np.ndarray, bg_rgb: np.ndarray) -> np.ndarray:
        """Pixels that differ from the empty-lightbox image, less grey shadows."""
        p = self.params
        if bg_rgb.shape != image_rgb.shape:
            raise MaskingError(
                f"background image {bg_rgb.shape} does not match the image {image_rgb.shape}"
            )
        a = cv2.GaussianBlur(image_rgb, (3, 3), 0).astype(np.int16)
        b = cv2.GaussianBlur(bg_rgb, (3, 3), 0).astype(np.int16)
        diff = np.abs(a - b).max(axis=2)
        changed = diff >= p.bg_diff
        va = a.max(axis=2).astype(np.float32)
        vb = np.maximum(b.max(axis=2).astype(np.float32), 1.0)
        ratio = va / vb
        chroma = a.max(axis=2) - a.min(axis=2)
        # a shadow: darker, still grey, and its colour direction unchanged
        an = a / np.maximum(va, 1.0)[..., None]
        bn = b / vb[..., None]
        same_hue = np.abs(an - bn).max(axis=2) < 0.08
        shadow = (ratio >= p.shadow_ratio) & (ratio < 1.0) & (chroma < p.chroma_min) & same_hue
        return changed & ~shadow

    # -- the pipeline --
    def mask(self, image_rgb: np.ndarray, context: MaskContext | None = None) -> np.ndarray:
        img = _check_image(image_rgb)
        p = self.params
        ctx = context or MaskContext()
        markers, marker_px = self._markers(img)
        fg = self.colour_mask(img)
        bg_img = ctx.background
        if bg_img is None and self.background is not None:
            bg_img = self.background.lookup(ctx.eye, ctx.stop)
        if bg_img is not None:
            fg |= self.background_mask(img, _check_image(bg_img))
        elif p.attach_dark:
            fg |= self._attached_dark(img, fg & ~markers, markers, marker_px)
        fg &= ~markers
        if p.close_px > 0:
            k = np.ones((p.close_px, p.close_px), np.uint8)
            fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_CLOSE, k).astype(bool)
        fg = self._keep_attached(fg)
        if p.grabcut and fg.any():
            fg = self._grabcut(img, fg, markers)
        if p.fill_holes_px > 0:
            fg = _fill_small_holes(fg, p.fill_holes_px)
        return fg & ~markers

    def _attached_dark(self, img, fg, markers, marker_px: float = 0.0) -> np.ndarray:
        """Dark achromatic regions (a black pot, deep shade) touching the coloured plant.
        ``marker_px``: the largest detected marker's area in this image (0: none found)."""
        p = self.params
        if not fg.any():
            return np.zeros_like(fg)
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        dark = ((hsv[..., 2] < p.dark_max) & ~markers & ~fg).astype(np.uint8)
        n, lab = cv2.connectedComponents(dark, connectivity=8)
        if n <= 1:
            return np.zeros_like(fg)
        near = cv2.dilate(fg.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        touching = np.unique(lab[near & (lab > 0)])
        touching = touching[touching > 0]
        if not len(touching):
            return np.zeros_like(fg)
        # black cells of a marker the plant hides in part border the marker's white: reject
        # dark components whose surroundings (outside the plant) are mostly white ... unless
        # larger than any whole marker in the image, which no marker's black part is: a black
        # pot stands against the white lightbox (its surroundings are white too).  Measured
        # (7 presets, 6 stops × 4 eyes): the dark parts that are not plant reach 0.36 of the
        # largest marker, a black pot in full view 1.2–4
        cand = np.isin(lab, touching).astype(np.uint8)
        k = np.ones((2 * p.ring_px + 1, 2 * p.ring_px + 1), np.uint8)
        ring_lab = cv2.dilate(lab.astype(np.float32) * cand, k).astype(np.int32)
        ring = (ring_lab > 0) & ~cand.astype(bool) & ~fg
        white = (hsv[..., 2] >= p.white_min) & (hsv[..., 1] < p.sat_min)
        n_ring = np.bincount(ring_lab[ring], minlength=n)
        n_white = np.bincount(ring_lab[ring & white], minlength=n)
        area = np.bincount(lab.ravel(), minlength=n)
        ok = [i for i in touching if n_white[i] <= p.ring_white_frac * max(n_ring[i], 1)
              or (marker_px > 0 and area[i] > marker_px)]
        return np.isin(lab, ok)

    def _keep_attached(self, fg: np.ndarray) -> np.ndarray:
        p = self.params
        n, lab, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
        if n <= 1:
            return fg
        areas = stats[1:, cv2.CC_STAT_AREA]
        main = 1 + int(np.argmax(areas))
        r = p.attach_px
        near = cv2.dilate(
            (lab == main).astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        ).astype(bool)
        keep = np.zeros(n, bool)
        keep[main] = True
        touching = np.unique(lab[near])
        big = 1 + np.flatnonzero(areas >= max(p.min_component_px, p.keep_frac * areas.max()))
        keep[touching] = True
        keep[big] = True
        keep[1 + np.flatnonzero(areas < p.min_component_px)] = False
        keep[main] = True
        keep[0] = False
        return keep[lab]

    def _grabcut(self, img, fg, markers) -> np.ndarray:
        p = self.params
        ys, xs = np.nonzero(fg)
        pad = 20
        y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, fg.shape[0])
        x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, fg.shape[1])
        sub = fg[y0:y1, x0:x1].astype(np.uint8)
        k = np.ones((5, 5), np.uint8)
        gc = np.full(sub.shape, cv2.GC_BGD, np.uint8)
        gc[cv2.dilate(sub, k).astype(bool)] = cv2.GC_PR_BGD
        gc[sub.astype(bool)] = cv2.GC_PR_FGD
        gc[cv2.erode(sub, k).astype(bool)] = cv2.GC_FGD
        gc[markers[y0:y1, x0:x1]] = cv2.GC_BGD
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        crop = np.ascontiguousarray(img[y0:y1, x0:x1])
        try:
            cv2.grabCut(crop, gc, None, bgd, fgd, p.grabcut_iters, cv2.GC_INIT_WITH_MASK)
        except cv2.error:
            return fg
        out = np.zeros_like(fg)
        out[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        return out


def _fill_small_holes(fg: np.ndarray, max_px: int) -> np.ndarray:
    inv = (~fg).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 1:
        return fg
    h, w = fg.shape
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    border = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    small = (stats[:, cv2.CC_STAT_AREA] <= max_px) & ~border
    small[0] = False
    return fg | small[lab]


# ---- SAM 2 --------------------------------------------------------------------------------

SAM2_CONFIGS = {  # checkpoint file name → the sam2 package's model config
    "sam2.1_hiera_tiny.pt": "configs/sam2.1/sam2.1_hiera_t.yaml",
    "sam2.1_hiera_small.pt": "configs/sam2.1/sam2.1_hiera_s.yaml",
    "sam2.1_hiera_base_plus.pt": "configs/sam2.1/sam2.1_hiera_b+.yaml",
    "sam2.1_hiera_large.pt": "configs/sam2.1/sam2.1_hiera_l.yaml",
    "sam2_hiera_tiny.pt": "configs/sam2/sam2_hiera_t.yaml",
    "sam2_hiera_small.pt": "configs/sam2/sam2_hiera_s.yaml",
    "sam2_hiera_base_plus.pt": "configs/sam2/sam2_hiera_b+.yaml",
    "sam2_hiera_large.pt": "configs/sam2/sam2_hiera_l.yaml",
}

_SAM2_HOWTO = (
    "download a SAM 2 checkpoint yourself (e.g. sam2.1_hiera_small.pt from "
    "https://github.com/facebookresearch/sam2#model-description) and pass its local path as "
    "Sam2Masker(checkpoint=...); Botany-Bot never downloads weights"
)


class Sam2Masker(Masker):
    """SAM 2 image predictor from a local checkpoint, prompted by the plant's colour.

    Prompts: ``context.prompt_box`` / ``context.prompt_points`` when given, else the bounding
    box and a few interior points of the :class:`LightboxMasker` mask.  The ArUco quads are cut
    from SAM's answer.  Weights are loaded from ``checkpoint`` only; nothing is downloaded.
    """

    def __init__(
        self,
        checkpoint: str | Path | None,
        *,
        model_config: str | None = None,
        device: str = "cpu",
        prompter: LightboxMasker | None = None,
    ):
        if checkpoint is None or str(checkpoint) == "":
            raise MaskingError(f"Sam2Masker needs a checkpoint path: {_SAM2_HOWTO}")
        path = Path(checkpoint).expanduser()
        if not path.exists():
            raise MaskingError(f"SAM 2 checkpoint not found at {path}: {_SAM2_HOWTO}")
        if not path.is_file():
            raise MaskingError(f"SAM 2 checkpoint {path} is not a file: {_SAM2_HOWTO}")
        config = model_config or SAM2_CONFIGS.get(path.name)
        if config is None:
            raise MaskingError(
                f"cannot tell the SAM 2 model config for checkpoint {path.name!r}; pass "
                f"model_config= (one of {sorted(set(SAM2_CONFIGS.values()))})"
            )
        if importlib.util.find_spec("sam2") is None:
            raise MaskingError(
                "the 'sam2' package is not installed: install it from a local clone "
                "(git clone https://github.com/facebookresearch/sam2 && pip install -e sam2) "
                "— Sam2Masker needs it as well as the checkpoint " + str(path)
            )
        build_sam = importlib.import_module("sam2.build_sam")
        predictor_mod = importlib.import_module("sam2.sam2_image_predictor")
        try:
            model = build_sam.build_sam2(config, str(path), device=device)
        except Exception as e:  # noqa: BLE001 - re-raised with what to fix
            raise MaskingError(f"could not load SAM 2 from {path} with {config}: {e}") from e
        self._predictor = predictor_mod.SAM2ImagePredictor(model)
        self._prompter = prompter or LightboxMasker()
        self.checkpoint = path

    def mask(self, image_rgb: np.ndarray, context: MaskContext | None = None) -> np.ndarray:
        img = _check_image(image_rgb)
        ctx = context or MaskContext()
        box, points = ctx.prompt_box, ctx.prompt_points
        coarse = None
        if box is None and points is None:
            coarse = self._prompter.mask(img, ctx)
            if not coarse.any():
                return coarse
            ys, xs = np.nonzero(coarse)
            box = (xs.min(), ys.min(), xs.max(), ys.max())
            core = cv2.erode(coarse.astype(np.uint8), np.ones((7, 7), np.uint8))
            cy, cx = np.nonzero(core if core.any() else coarse)
            pick = np.linspace(0, len(cx) - 1, num=min(5, len(cx))).astype(int)
            points = np.stack([cx[pick], cy[pick]], axis=1)
        self._predictor.set_image(img)
        masks, scores, _ = self._predictor.predict(
            point_coords=None if points is None else np.asarray(points, np.float32),
            point_labels=None if points is None else np.ones(len(points), np.int32),
            box=None if box is None else np.asarray(box, np.float32),
            multimask_output=True,
        )
        best = np.asarray(masks[int(np.argmax(scores))]).astype(bool)
        return best & ~self._prompter.marker_mask(img)


def default_masker(background: BackgroundModel | None = None) -> Masker:
    return LightboxMasker(background=background)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (1.0 when both are empty)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
