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
    untextured_shadows,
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


def _asphalt(rng, shape=SHAPE):
    """A grey, textured floor (blurred noise around grey 120), as uint8 BGR."""
    import cv2

    noise = cv2.GaussianBlur(rng.normal(0, 40, shape).astype(np.float32), (0, 0), 1.0)
    grey = np.clip(120 + noise, 0, 255)
    return np.repeat(grey[:, :, None], 3, axis=2).astype(np.uint8)


def _ncc_at(a, b, r, c, w):
    """Brute-force reference: the correlation of two grey images over the w x w box at (r, c)."""
    h = w // 2
    x = a[r - h : r + h + 1, c - h : c + h + 1].astype(float).ravel()
    y = b[r - h : r + h + 1, c - h : c + h + 1].astype(float).ravel()
    cov = float(np.mean((x - x.mean()) * (y - y.mean())))
    return cov / (float(x.std() * y.std()) + 1.0)


def test_untextured_shadows_are_objects_of_the_background_colour_not_cast_shadows(rng):
    bg = _asphalt(rng)
    img = bg.copy()
    img[20:60, 20:60] = (0.6 * bg[20:60, 20:60]).astype(np.uint8)  # a cast shadow keeps the texture
    img[60:100, 100:140] = 80  # a plain grey coat, darker than the floor
    smooth = bg.copy()
    smooth[:, :80] = 120  # a smooth floor cannot tell
    shadow = np.zeros(SHAPE, bool)
    shadow[20:60, 20:60] = shadow[60:100, 100:140] = True
    out = untextured_shadows(img, bg, shadow, 7, 0.5, 4.0)
    assert not out[23:57, 23:57].any()
    assert out[63:97, 103:137].mean() > 0.99  # all but where the floor happens to be smooth
    assert not out[~shadow].any()
    img2 = img.copy()
    img2[20:60, 20:60] = 80
    out2 = untextured_shadows(img2, smooth, shadow, 7, 0.5, 4.0)
    assert not out2[23:57, 23:57].any() and out2[63:97, 103:137].mean() > 0.99
    # the box filters give the brute-force correlation where the decision is made
    import cv2

    a = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    b = cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY)
    assert _ncc_at(a, b, 40, 40, 7) > 0.9
    for r, c in [(30, 30), (45, 50), (80, 120)]:
        assert out[r, c] == (shadow[r, c] and _ncc_at(a, b, r, c, 7) < 0.5)


def test_the_texture_test_finds_a_grey_coat_that_mog2_calls_shadow(rng):
    floor = [_asphalt(rng)]
    frame = floor[0].copy()
    frame[30:90, 60:100] = (0.75 * np.median(floor[0])).astype(np.uint8)  # grey coat, 25 % darker than the floor
    frame[10:30, 10:50] = (0.7 * floor[0][10:30, 10:50]).astype(np.uint8)  # its cast shadow
    found = {}
    for window in (0, 7):
        model = CameraBackground(PreprocessConfig(shadow_texture_window_px=window, open_px=0, close_px=0), SHAPE)
        model.seed(floor)
        found[window] = model.foreground(model.prepare(frame))
    coat = (slice(33, 87), slice(63, 97))
    assert found[0][coat].mean() < 0.5  # MOG2 alone: mostly shadow
    assert found[7][coat].mean() > 0.9
    # the cast shadow stays background (as much as MOG2 alone calls it so)
    inner = (slice(14, 26), slice(14, 46))
    assert found[7][inner].mean() <= found[0][inner].mean() + 0.02


def _lamp(shape=SHAPE, peak=0.5, centre=(80, 110), sigma=60.0):
    """A smooth bright patch: the gain of a lamp's light over the image."""
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return 1.0 + peak * np.exp(-((yy - centre[0]) ** 2 + (xx - centre[1]) ** 2) / (2 * sigma**2))


def test_local_gain_follows_a_lamp_but_not_a_person(rng):
    from services.preprocess.background import local_gain

    ref = rng.uniform(40, 170, size=(*SHAPE, 3)).astype(np.float32)
    lamp = _lamp()
    img = np.clip(ref * lamp[..., None], 0, 255).astype(np.uint8)
    img[30:100, 40:60] = (30, 30, 200)
    field = local_gain(img, ref, 10, 5)
    assert field.shape == SHAPE and field.dtype == np.float32
    assert np.abs(field - lamp).max() < 0.12
    # the person (2 x 7 blocks) does not bend the field: their own ratio is far from it
    assert np.abs(field - lamp)[30:100, 40:60].max() < 0.1
    np.testing.assert_allclose(local_gain(ref.astype(np.uint8), ref, 10, 5), 1.0, atol=0.02)


def test_with_the_local_gain_a_lamp_is_not_foreground_and_a_person_still_is(rng):
    base, frames = _scene(rng, 12)
    seed = [np.clip(base + rng.normal(0, 2.0, base.shape), 0, 255).astype(np.uint8) for _ in range(3)]
    lit = [np.clip(f * _lamp()[..., None], 0, 255).astype(np.uint8) for f in frames]
    person = np.zeros(SHAPE, bool)
    person[40:90, 10 + 4 * 11 : 30 + 4 * 11] = True
    for block, expect_floor in ((10, 0.01), (0, 0.2)):
        model = CameraBackground(PreprocessConfig(local_gain_block_px=block), SHAPE)
        model.seed(seed)
        mask = _run(model, lit)[-1]
        floor = mask[~person].mean()
        assert (floor < expect_floor) if block else (floor > expect_floor), (block, floor)
        assert mask[person].mean() > 0.9
