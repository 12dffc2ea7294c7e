import json
import math

import pytest

from services.preprocess import PreprocessConfig


def test_defaults_are_valid_and_documented_values():
    c = PreprocessConfig()
    assert c.voxel_size_m == 0.03 and c.bgs_scale == 0.5 and c.carve_min_votes == 2
    assert c.grid_bounds is None and c.grid_z_range_m == (0.0, 2.4) and c.coverage_heights_m == (0.5, 1.8)
    assert c.min_person_voxels == math.ceil(0.015 / 0.03**3)


def test_round_trip_through_json_keeps_every_parameter():
    c = PreprocessConfig(voxel_size_m=0.02, grid_bounds=(-2, 2, -2, 2, 0, 2), torso_slab_m=(0.3, 0.6), chunk_frames=7)
    doc = json.loads(json.dumps(c.to_dict()))
    assert doc["grid_bounds"] == [-2.0, 2.0, -2.0, 2.0, 0.0, 2.0]
    back = PreprocessConfig.from_dict(doc)
    assert back == c
    assert back.grid_bounds == (-2.0, 2.0, -2.0, 2.0, 0.0, 2.0) and isinstance(back.torso_slab_m, tuple)
    assert PreprocessConfig.from_dict({}) == PreprocessConfig()


def test_integers_given_for_floats_are_stored_as_floats():
    c = PreprocessConfig(learning_rate=1, voxel_size_m=0.05)
    assert isinstance(c.learning_rate, float) and c.learning_rate == 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"voxel_size_m": 0.0}, "voxel_size_m must be between 0.005 and 0.5 metres"),
        ({"bgs_scale": 1.5}, r"bgs_scale must be in \(0, 1\]"),
        ({"connectivity": 8}, "connectivity must be 6 or 26"),
        ({"scale_mode": "zoom"}, "scale_mode must be one of pixels_per_metre, height"),
        ({"grid_bounds": (1, 0, 0, 1, 0, 1)}, "grid_bounds must be None or"),
        ({"canny_low": 200.0}, "canny_low must be between 0 and canny_high"),
        ({"warmup_frames": 2.5}, "warmup_frames must be an integer"),
        ({"selective_update": 1}, "selective_update must be true or false"),
        ({"learning_rate": float("nan")}, "learning_rate must be a finite number"),
        ({"coverage_min_views": 0}, "coverage_min_views must be None or an integer >= 1"),
        ({"torso_slab_m": (0.6, 0.3)}, "torso_slab_m must be"),
        ({"shadow_texture_window_px": 4}, "shadow_texture_window_px must be 0 or an odd number >= 3"),
        ({"shadow_min_correlation": 1.5}, r"shadow_min_correlation must be in \[-1, 1\]"),
        ({"max_person_volume_m3": 0.01}, "max_person_volume_m3 must be > min_person_volume_m3"),
        ({"camera_keep_confirmed_m3": -1.0}, "camera_keep_confirmed_m3 must be >= 0"),
        ({"grid_side_margin_m": -0.1}, "grid_side_margin_m must be >= 0"),
        ({"seed_passes": -1}, "seed_passes must be >= 0"),
        ({"seed_min_samples": 0}, "seed_min_samples must be >= 1"),
        ({"seed_static_fraction": 1.5}, r"seed_static_fraction must be in \[0, 1\]"),
        ({"local_gain_block_px": 1}, "local_gain_block_px must be 0 or >= 2"),
        ({"local_gain_median_blocks": 4}, "local_gain_median_blocks must be an odd number >= 1"),
    ],
)
def test_invalid_values_are_refused_naming_the_parameter(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PreprocessConfig(**kwargs)


def test_from_dict_refuses_unknown_keys_and_non_objects():
    with pytest.raises(ValueError, match=r"unknown preprocess parameter.*voxel_size"):
        PreprocessConfig.from_dict({"voxel_size": 0.03})
    with pytest.raises(ValueError, match="must be a JSON object"):
        PreprocessConfig.from_dict([1, 2])
    with pytest.raises(ValueError, match="grid_bounds must be a list"):
        PreprocessConfig.from_dict({"grid_bounds": 3})
