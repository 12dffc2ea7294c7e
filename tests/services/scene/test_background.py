import numpy as np

from services.scene.background import (
    Library,
    ProceduralSource,
    VideoSource,
    build_environment,
    find_backgrounds,
    floor_texture,
)


def test_without_data_everything_is_procedural_and_some_of_it_moves():
    env = build_environment(np.random.default_rng(0), Library(), 10.0)
    assert all(s.startswith("procedural") for s in env.sources)
    moving = [p.source for p in env.panels if p.source.animated]
    assert moving
    a, b = moving[0].frame(0.0), moving[0].frame(2.0)
    assert a.shape == b.shape and not np.array_equal(a, b)
    assert env.train is not None and env.train.speed > 5
    env.close()


def test_environments_are_reproducible_from_their_seed():
    a = build_environment(np.random.default_rng(5), Library(), 10.0)
    b = build_environment(np.random.default_rng(5), Library(), 10.0)
    np.testing.assert_array_equal(a.floor, b.floor)
    assert [p.width for p in a.panels] == [p.width for p in b.panels]
    assert a.lighting.sun(3.0) == b.lighting.sun(3.0)
    np.testing.assert_array_equal(a.panels[0].source.frame(1.0), b.panels[0].source.frame(1.0))


def test_illumination_changes_over_time():
    env = build_environment(np.random.default_rng(2), Library(), 20.0)
    sun = np.array([env.lighting.sun(t) for t in np.linspace(0, 20, 200)])
    assert sun.max() / sun.min() > 1.15
    lamp = np.array([env.lighting.lamp_position(t) for t in (0.0, 10.0)])
    assert np.linalg.norm(lamp[1] - lamp[0]) > 0.1 or env.lighting.lamp(0.0) != env.lighting.lamp(10.0)


def test_procedural_source_walkers_move():
    s = ProceduralSource(np.random.default_rng(1), animated=True)
    assert not np.array_equal(s.frame(0.0), s.frame(0.5))
    still = ProceduralSource(np.random.default_rng(1), animated=False)
    assert still.frame(0.0) is still.frame(3.0)


def test_real_footage_is_found_and_plays(shared_data):
    lib = find_backgrounds(shared_data)
    assert {p.name for p in lib.videos} == {"vtest.avi", "tree.avi"}
    assert len(lib.stills) == 6 and lib.textures
    vtest = next(p for p in lib.videos if p.name == "vtest.avi")
    src = VideoSource(vtest, offset=5.0, crop=(0.0, 0.5), mirror=False)
    a, b, c = src.frame(0.0), src.frame(0.05), src.frame(1.5)
    assert a.shape[1] == 384 and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)  # 10 fps footage, 20 Hz sequence
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 1.0  # the pedestrians moved
    # going back in time reopens the file and gives the same frame again
    np.testing.assert_array_equal(src.frame(0.0), a)
    src.close()
    env = build_environment(np.random.default_rng(3), lib, 10.0)
    assert any(s.endswith((".jpg", ".png")) or "avi" in s for s in env.sources)
    assert floor_texture(np.random.default_rng(0), lib).shape == (512, 512, 3)
    env.close()
