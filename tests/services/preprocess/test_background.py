import numpy as np
import pytest

from services.preprocess import PreprocessConfig
from services.preprocess.background import (
    CameraBackground,
    clean_mask,
    clipped_pixels,
    compensate,
    illumination_gain,
    median_image,
    to_processing,
)

SHAPE = (120, 160)


def _scene(rng, n=30):
    base = rng.uniform(40, 200, size=(*SHAPE, 3)).astype(np.float32)
    frames = []
    for k in range(n):
        img = base + rng.normal(0, 2.0, base.shape)
        x = 10 + 4 * k
        img[40:90, x : x + 20] = (30, 30, 200)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return base, frames


def test_illumination_gain_recovers_a_global_change_despite_a_person(rng):
    base, frames = _scene(rng)
    brighter = np.clip(frames[5].astype(np.float32) * [1.2, 1.1, 0.9], 0, 255).astype(np.uint8)
    gain = illumination_gain(brighter, base, stride=3)
    np.testing.assert_allclose(gain, [1.2, 1.1, 0.9], atol=0.02)
    back = compensate(brighter, gain).astype(float)
    assert np.abs(back - frames[5])[:30].mean() < 2.0
    np.testing.assert_array_equal(compensate(frames[0], np.ones(3)), frames[0])


def test_clipped_pixels_are_those_a_brighter_light_saturated():
    img = np.full((4, 4, 3), 100, np.uint8)
    ref = np.full((4, 4, 3), 100, np.float32)
    img[0, 0, 2] = img[0, 1, 2] = 255
    ref[0, 0, 2] = 240  # would saturate at gain 1.3: clipped
    img[1, 1, 0] = 0
    ref[1, 1, 0] = 3
    out = clipped_pixels(img, ref, np.array([1.0, 1.0, 1.3]))
    # (0, 1) is saturated over a background of 100: a bright object, not a clipped background
    assert out[0, 0] and not out[0, 1] and out.sum() == 1
    assert clipped_pixels(img, ref, np.array([0.7, 1.0, 1.0]))[1, 1]
    assert not clipped_pixels(img, ref, np.ones(3)).any()


def test_median_image_removes_a_moving_person_even_across_a_light_change(rng):
    base, frames = _scene(rng)
    frames = [f if k < 15 else np.clip(f * 1.25, 0, 255).astype(np.uint8) for k, f in enumerate(frames)]
    med = median_image(frames[::2]).astype(np.float32)
    person_path = np.zeros(SHAPE, bool)
    person_path[40:90, 10:140] = True
    # no trace of the person: the path looks like the background, at one of the two light levels
    err = np.abs(med - base)[person_path]
    err2 = np.abs(med - np.clip(base * 1.25, 0, 255))[person_path]
    assert min(np.median(err), np.median(err2)) < 4.0
    with pytest.raises(ValueError, match="at least one image"):
        median_image([])


def test_clean_mask_drops_shadows_and_speckle():
    raw = np.zeros((40, 40), np.uint8)
    raw[10:30, 10:30] = 255
    raw[2, 2] = 255
    raw[35:38, 0:40] = 127
    m = clean_mask(raw, PreprocessConfig(open_px=3, close_px=5))
    assert m[20, 20] and not m[2, 2] and not m[36].any()
    assert abs(int(m.sum()) - 400) < 20


def test_to_processing_resizes_and_replicates_grey():
    grey = np.zeros((240, 320), np.uint8)
    out = to_processing(grey, (120, 160))
    assert out.shape == (120, 160, 3) and out.dtype == np.uint8
    with pytest.raises(ValueError, match="uint8"):
        to_processing(np.zeros((4, 4, 3), np.float32), (2, 2))


def _run(model, frames, protect_box=None):
    masks = []
    for f in frames:
        img = model.prepare(f)
        m = model.foreground(img)
        protect = None
        if protect_box is not None:
            protect = np.zeros(SHAPE, bool)
            protect[protect_box] = True
        model.update(img, protect)
        masks.append(m)
    return masks


def test_a_seeded_model_finds_a_person_and_ignores_a_light_change(rng):
    base, frames = _scene(rng, 12)
    cfg = PreprocessConfig()
    model = CameraBackground(cfg, SHAPE)
    model.seed([np.clip(base + rng.normal(0, 2.0, base.shape), 0, 255).astype(np.uint8) for _ in range(3)])
    lit = [np.clip(f * 1.3, 0, 255).astype(np.uint8) for f in frames[6:]]
    masks = _run(model, frames[:6] + lit)
    for k, m in enumerate(masks):
        x = 10 + 4 * k
        truth = np.zeros(SHAPE, bool)
        truth[40:90, x : x + 20] = True
        iou = (m & truth).sum() / (m | truth).sum()
        assert iou > 0.8, (k, iou)
    off = CameraBackground(PreprocessConfig(illumination_compensation=False), SHAPE)
    off.seed([base.astype(np.uint8)])
    assert _run(off, lit[:1])[0].mean() > 0.3


def test_selective_update_keeps_a_person_standing_still(rng):
    base = rng.uniform(40, 200, size=(*SHAPE, 3)).astype(np.float32)
    still = base.copy()
    still[40:90, 60:80] = (30, 30, 200)
    frames = [np.clip(still + rng.normal(0, 2.0, base.shape), 0, 255).astype(np.uint8) for _ in range(40)]
    box = (slice(35, 95), slice(55, 85))
    for selective, expect in ((True, 0.9), (False, 0.1)):
        cfg = PreprocessConfig(selective_update=selective, learning_rate=0.1)
        model = CameraBackground(cfg, SHAPE)
        model.seed([base.astype(np.uint8)])
        masks = _run(model, frames, protect_box=box)
        covered = masks[-1][40:90, 60:80].mean()
        assert (covered > expect) if selective else (covered < expect), covered
