"""Per-camera foreground masks: Zivkovic's adaptive Gaussian mixture (OpenCV's MOG2).

Robustness measures, each a parameter of :class:`~services.preprocess.config.PreprocessConfig`:

* the model is seeded with empty-scene frames (``background/``) or, without them, with the
  per-pixel median of frames spread over the sequence, so that it starts without the people;
* each frame is divided by its per-channel gain against the seed image (the median of the pixel
  ratios on a sparse grid), so that a global change of illumination is not foreground; pixels
  that the change saturated (or blackened) cannot be restored and are not foreground either;
* then by a smooth local gain field (:func:`local_gain`), so that a lamp that moves or flickers does
  not make the floor under it foreground;
* MOG2's shadow detection: shadow pixels (a darker copy of the background's colour) are background,
  but only where they keep the background's texture (:func:`untextured_shadows`): a grey coat on
  a grey floor is a darker copy of its colour too, and MOG2 alone would call it shadow;
* an opening removes speckle, a closing fills small gaps;
* selective update: the pixels of the people found by carving are not learnt, so that a person
  standing still does not fade into the background while the rest of the scene (moving clutter,
  slow light changes) is learnt at ``learning_rate``.

Everything here is deterministic: the same images in the same order give the same masks.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from services.preprocess.config import PreprocessConfig

Image = NDArray[np.uint8]
BoolImage = NDArray[np.bool_]

_GAIN_RANGE = (16.0, 240.0)


def create_subtractor(config: PreprocessConfig) -> cv2.BackgroundSubtractorMOG2:
    """A MOG2 subtractor with the configuration's parameters."""
    sub = cv2.createBackgroundSubtractorMOG2(
        history=config.mog2_history,
        varThreshold=config.mog2_var_threshold,
        detectShadows=config.mog2_detect_shadows,
    )
    sub.setNMixtures(config.mog2_n_mixtures)
    sub.setBackgroundRatio(config.mog2_background_ratio)
    sub.setShadowThreshold(config.mog2_shadow_threshold)
    sub.setVarInit(config.mog2_var_init)
    sub.setVarMin(config.mog2_var_min)
    sub.setVarMax(max(config.mog2_var_init, config.mog2_var_min) * 5.0)
    return sub


def as_bgr(image: NDArray[np.uint8]) -> Image:
    """An image as ``(H, W, 3)`` uint8 (grey images are replicated)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 images, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) BGR or (H, W) grey images, got shape {img.shape}")
    return img


def to_processing(image: NDArray[np.uint8], shape: tuple[int, int]) -> Image:
    """A frame resized to the processing resolution ``(rows, cols)`` (area averaging)."""
    img = as_bgr(image)
    if img.shape[:2] == shape:
        return np.ascontiguousarray(img)
    out = np.asarray(cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    return out


def normalise_gains(images: NDArray[np.uint8], stride: int = 6) -> NDArray[np.uint8]:
    """Images of one size, each divided by its gain against their plain per-pixel median.

    Parameters
    ----------
    images : (K, h, w, 3) uint8 array
    stride : int
        Sampling step of the pixels for the gain (:func:`illumination_gain`).

    Returns
    -------
    (K, h, w, 3) uint8 array
        The images themselves when K <= 2 (a median of two cannot tell which one changed).
    """
    stack = np.asarray(images)
    if stack.ndim != 4 or stack.shape[3] != 3 or stack.dtype != np.uint8:
        raise ValueError(f"images must be a (K, h, w, 3) uint8 array, got {stack.dtype} {stack.shape}")
    if len(stack) <= 2:
        return stack
    first = np.median(stack, axis=0).astype(np.float32)
    return np.stack([compensate(im, illumination_gain(im, first, stride)) for im in stack])


def median_image(images: Sequence[NDArray[np.uint8]], stride: int = 6) -> Image:
    """The per-pixel, per-channel median of images of one size: an empty scene where people move.

    Each image is first divided by its gain against the plain median (:func:`normalise_gains`),
    so that frames taken under different light do not shift the median where a person passed.
    """
    if not images:
        raise ValueError("median_image needs at least one image")
    stack = normalise_gains(np.stack([as_bgr(im) for im in images]), stride)
    out: Image = np.median(stack, axis=0).round().astype(np.uint8)
    return out


def illumination_gain(image: Image, reference: NDArray[np.float32], stride: int) -> NDArray[np.float64]:
    """Per-channel gain of ``image`` against ``reference``: the median ratio over a sparse pixel grid.

    Pixels near black or saturated in the reference are ignored; the median makes the gain robust
    to the people and clutter as long as they cover less than half of the sampled pixels.

    Returns
    -------
    (3,) float array
        1 where a channel has no usable pixels.
    """
    a = image[::stride, ::stride].reshape(-1, 3).astype(np.float64)
    r = reference[::stride, ::stride].reshape(-1, 3).astype(np.float64)
    gain = np.ones(3)
    for ch in range(3):
        ok = (r[:, ch] >= _GAIN_RANGE[0]) & (r[:, ch] <= _GAIN_RANGE[1]) & (a[:, ch] < 255)
        if ok.sum() >= 16:
            gain[ch] = float(np.median(a[ok, ch] / r[ok, ch]))
    return np.clip(gain, 0.05, 20.0)


def _median_last_axis(a: NDArray[np.float32]) -> NDArray[np.float32]:
    """The median along the last axis ignoring NaN (NaN where a row has none), without warnings."""
    s = np.sort(a, axis=-1)  # NaN sorts last
    n = np.isfinite(s).sum(axis=-1)
    lo = np.take_along_axis(s, (np.maximum(n - 1, 0) // 2)[..., None], axis=-1)[..., 0]
    hi = np.take_along_axis(s, (n // 2)[..., None].clip(max=s.shape[-1] - 1), axis=-1)[..., 0]
    out: NDArray[np.float32] = np.where(n > 0, 0.5 * (lo + hi), np.nan).astype(np.float32)
    return out


def local_gain(image: Image, reference: NDArray[np.float32], block: int, median_blocks: int) -> NDArray[np.float32]:
    """The smooth gain field of ``image`` against ``reference``: local light (a lamp), not objects.

    Per block of ``block`` x ``block`` pixels, the median ratio of the grey levels (pixels near black
    or saturated in the reference ignored; a block needs a quarter of its pixels, else it has no
    value); then per block the median over the ``median_blocks`` x ``median_blocks`` blocks around
    it, so that an object covering fewer than half of them (a person) does not count; then a
    Gaussian of one block and bilinear interpolation to every pixel.

    Parameters
    ----------
    image : (h, w, 3) uint8 array
    reference : (h, w, 3) float array
    block : int
        Pixels, >= 2.
    median_blocks : int
        Odd, >= 1.

    Returns
    -------
    (h, w) float32 array
        Clipped to [0.2, 5]; 1 where no block around has a value.
    """
    a = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    r = cv2.cvtColor(np.clip(reference, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY).astype(np.float32)
    h, w = a.shape
    nr, nc = max(1, h // block), max(1, w // block)
    bh, bw = min(block, h), min(block, w)
    ok = (r >= _GAIN_RANGE[0]) & (r <= _GAIN_RANGE[1]) & (a < 255)
    ratio = np.where(ok, (a + 1.0) / (r + 1.0), np.nan).astype(np.float32)
    blocks = ratio[: nr * bh, : nc * bw].reshape(nr, bh, nc, bw).transpose(0, 2, 1, 3).reshape(nr, nc, -1)
    g = _median_last_axis(blocks)
    g[np.isfinite(blocks).sum(axis=2) < (bh * bw) // 4] = np.nan
    pad = median_blocks // 2
    windows = np.lib.stride_tricks.sliding_window_view(
        np.pad(g, pad, mode="constant", constant_values=np.nan), (median_blocks, median_blocks)
    )
    gm = _median_last_axis(windows.reshape(nr, nc, -1))
    gm = np.where(np.isfinite(gm), gm, 1.0).astype(np.float32)
    gm = np.asarray(cv2.GaussianBlur(gm, (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE), dtype=np.float32)
    field = np.asarray(cv2.resize(gm, (w, h), interpolation=cv2.INTER_LINEAR), dtype=np.float32)
    out: NDArray[np.float32] = np.clip(field, 0.2, 5.0)
    return out


def compensate(image: Image, gain: NDArray[np.float64]) -> Image:
    """``image / gain`` per channel, rounded and saturated to uint8."""
    if np.allclose(gain, 1.0, atol=1e-3):
        return image
    inv = 1.0 / gain
    scaled = cv2.multiply(image, (float(inv[0]), float(inv[1]), float(inv[2]), 0.0), dtype=cv2.CV_8U)
    out = np.asarray(scaled, dtype=np.uint8)
    return out


def clipped_pixels(
    image: Image, reference: NDArray[np.float32], gain: NDArray[np.float64], tolerance: float = 0.02
) -> BoolImage:
    """Pixels whose background the compensation cannot restore: the light change saturated them.

    A pixel is clipped in a channel that got brighter (gain above ``1 + tolerance``) when it is
    saturated and the reference times the gain would be too (likewise black for a darker light).
    A saturated pixel over a background that would not saturate is a real change: not clipped.
    """
    out = np.zeros(image.shape[:2], dtype=bool)
    for ch in range(3):
        if gain[ch] > 1 + tolerance:
            out |= (image[:, :, ch] >= 254) & (reference[:, :, ch] * gain[ch] >= 250)
        elif gain[ch] < 1 - tolerance:
            out |= (image[:, :, ch] <= 1) & (reference[:, :, ch] * gain[ch] <= 5)
    return out


def untextured_shadows(
    image: Image, background: Image, shadow: BoolImage, window: int, min_correlation: float, min_texture: float
) -> BoolImage:
    """The shadow pixels that do not keep the background's texture: objects of the background's colour.

    A cast shadow darkens the surface under it and keeps its texture; an object whose colour is a
    darker copy of the background (grey clothes on a grey floor) does not. Per pixel, the normalised
    cross-correlation of the grey frame and the grey background image over a ``window`` x ``window``
    box is compared with ``min_correlation``; where the background is too smooth to tell (its grey
    standard deviation in the box below ``min_texture`` grey levels) the shadow stays a shadow.

    Parameters
    ----------
    image, background : (h, w, 3) uint8 arrays
        The (compensated) frame and MOG2's background image, processing resolution.
    shadow : (h, w) bool array
        MOG2's shadow pixels.
    window : int
        Box size in pixels (odd, >= 3).
    min_correlation : float
        In [-1, 1].
    min_texture : float
        Grey levels.

    Returns
    -------
    (h, w) bool array
        A subset of ``shadow``.
    """
    if not shadow.any():
        return shadow
    a = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    b = cv2.cvtColor(background, cv2.COLOR_BGR2GRAY).astype(np.float32)
    size = (window, window)

    def box(x: NDArray[np.float32]) -> NDArray[np.float32]:
        out = np.asarray(cv2.boxFilter(x, cv2.CV_32F, size, borderType=cv2.BORDER_REFLECT), dtype=np.float32)
        return out

    ma, mb = box(a), box(b)
    va = np.maximum(box(a * a) - ma * ma, 0.0)
    vb = np.maximum(box(b * b) - mb * mb, 0.0)
    cov = box(a * b) - ma * mb
    textured = vb >= min_texture**2
    # + 1: a flat patch on a textured floor (va ~ 0, rounding noise in cov) has no correlation
    ncc = cov / (np.sqrt(va * vb) + 1.0)
    out: BoolImage = shadow & textured & (ncc < min_correlation)
    return out


def _ellipse(d: int) -> NDArray[np.uint8]:
    return np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d)), dtype=np.uint8)


def clean_mask(raw: NDArray[np.uint8], config: PreprocessConfig) -> BoolImage:
    """MOG2 output (255 foreground, 127 shadow, 0 background) to a bool mask, opened then closed."""
    m = (raw == 255).astype(np.uint8)
    if config.open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _ellipse(config.open_px))
    if config.close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _ellipse(config.close_px))
    out: BoolImage = m > 0
    return out


class CameraBackground:
    """The background model of one camera: MOG2 plus its seed image for illumination compensation.

    Parameters
    ----------
    config : PreprocessConfig
    shape : (rows, cols)
        Processing resolution.
    """

    def __init__(self, config: PreprocessConfig, shape: tuple[int, int]) -> None:
        self.config = config
        self.shape = shape
        self.subtractor = create_subtractor(config)
        self.reference: NDArray[np.float32] | None = None
        self.unreliable: BoolImage | None = None

    def prepare(self, frame: NDArray[np.uint8]) -> Image:
        """A full-size frame at processing resolution, compensated for illumination.

        Sets :attr:`unreliable` to the pixels the compensation could not restore (:func:`clipped_pixels`).
        """
        img = to_processing(frame, self.shape)
        self.unreliable = None
        if self.config.illumination_compensation:
            if self.reference is None:
                self.reference = img.astype(np.float32)
            else:
                gain = illumination_gain(img, self.reference, self.config.gain_stride_px)
                if not np.allclose(gain, 1.0, atol=1e-3):
                    clipped = clipped_pixels(img, self.reference, gain)
                    self.unreliable = clipped if clipped.any() else None
                img = compensate(img, gain)
                if self.config.local_gain_block_px:
                    field = local_gain(
                        img, self.reference, self.config.local_gain_block_px, self.config.local_gain_median_blocks
                    )
                    img = np.asarray(cv2.divide(img, cv2.merge([field, field, field]), dtype=cv2.CV_8U), dtype=np.uint8)
        return img

    def seed(self, images: Sequence[NDArray[np.uint8]]) -> None:
        """Teach the model an empty scene: ``seed_repeats`` images, cycling through ``images`` (full size)."""
        if not images:
            return
        small = [to_processing(im, self.shape) for im in images]
        self.reference = np.mean(np.stack(small).astype(np.float32), axis=0)
        for n in range(self.config.seed_repeats):
            self.subtractor.apply(small[n % len(small)], learningRate=1.0 / (n + 1))

    def learn(self, frame: NDArray[np.uint8]) -> None:
        """Warm-up: learn a full-size frame at ``warmup_learning_rate``."""
        self.subtractor.apply(self.prepare(frame), learningRate=self.config.warmup_learning_rate)

    def foreground(self, prepared: Image) -> BoolImage:
        """The cleaned foreground mask of a prepared frame (processing resolution).

        With ``selective_update`` the model is not changed here (:meth:`update` learns the frame
        once the people are known); otherwise it learns the frame at ``learning_rate``.
        """
        rate = 0.0 if self.config.selective_update else self.config.learning_rate
        raw = np.asarray(self.subtractor.apply(prepared, learningRate=rate), dtype=np.uint8)
        cfg = self.config
        if cfg.shadow_texture_window_px:
            shadow = raw == 127
            if shadow.any():
                bg = self.subtractor.getBackgroundImage()
                if bg is not None and bg.shape == prepared.shape:
                    raw[
                        untextured_shadows(
                            prepared,
                            np.asarray(bg, dtype=np.uint8),
                            shadow,
                            cfg.shadow_texture_window_px,
                            cfg.shadow_min_correlation,
                            cfg.shadow_min_texture,
                        )
                    ] = 255
        if self.unreliable is not None:
            raw[self.unreliable] = 0
        return clean_mask(raw, self.config)

    def update(self, prepared: Image, protect: BoolImage | None, failed: bool = False) -> None:
        """Learn a prepared frame, except the ``protect`` pixels (people), which keep their background.

        A ``failed`` frame (its mask covered too much of the image) is learnt whole at
        ``failed_learning_rate``, so that the model recovers from a change it could not follow.
        """
        if failed:
            self.subtractor.apply(prepared, learningRate=self.config.failed_learning_rate)
            return
        if not self.config.selective_update:
            return
        img = prepared
        if protect is not None and protect.any():
            bg = self.subtractor.getBackgroundImage()
            if bg is not None and bg.shape == prepared.shape:
                img = prepared.copy()
                img[protect] = bg[protect]
        self.subtractor.apply(img, learningRate=self.config.learning_rate)
