import numpy as np
import pytest

from services.io.files import FormatError
from services.io.trc import parse_trc, pose2sim_yup_to_zup, read_trc

TRC = "multiview/pose2sim_demo_singleperson/reference_pose3d_markerless/S00_P00_T01_BalancingTrial_0-100.trc"


def trc_text(points, names, units="m", rate=50, start=0, blank_after_header=False):
    n_frames, n_markers = points.shape[:2]
    lines = [
        "PathFileType\t4\t(X/Y/Z)\tx.trc",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{n_frames}\t{n_markers}\t{units}\t{rate}\t{start}\t{n_frames}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(n_markers)),
    ]
    if blank_after_header:
        lines.append("")
    for f in range(n_frames):
        vals = ["" if np.isnan(v) else repr(float(v)) for v in points[f].ravel()]
        lines.append("\t".join([str(start + f), repr((start + f) / rate), *vals]))
    return "\n".join(lines) + "\n"


def test_parse_round_trip_in_metres(rng):
    pts = rng.normal(size=(4, 3, 3))
    pts[2, 1] = np.nan
    data = parse_trc(trc_text(pts, ["A", "B", "C"], start=7))
    assert data.markers == ("A", "B", "C") and data.units == "m" and data.data_rate == 50.0
    assert data.frames.tolist() == [7, 8, 9, 10]
    np.testing.assert_allclose(data.times, np.arange(7, 11) / 50)
    np.testing.assert_array_equal(data.points, pts)  # NaN where the fields are empty
    np.testing.assert_array_equal(data.marker("B"), pts[:, 1])
    with pytest.raises(KeyError, match="no marker named 'D'; markers are A, B, C"):
        data.marker("D")


@pytest.mark.parametrize(("units", "scale"), [("mm", 1e-3), ("cm", 1e-2), ("m", 1.0)])
def test_units_are_converted_to_metres(rng, units, scale):
    pts = rng.uniform(-1000, 1000, size=(2, 2, 3))
    data = parse_trc(trc_text(pts, ["A", "B"], units=units, blank_after_header=True))
    np.testing.assert_allclose(data.points, pts * scale, rtol=1e-15)
    assert data.units == units


def test_trailing_empty_fields_may_be_missing(rng):
    pts = rng.normal(size=(2, 2, 3))
    text = trc_text(pts, ["A", "B"])
    lines = text.splitlines()
    lines[-1] = "\t".join(lines[-1].split("\t")[:4])  # last frame: B missing entirely, A's z too
    data = parse_trc("\n".join(lines))
    assert np.isnan(data.points[1, 1]).all() and np.isnan(data.points[1, 0, 2])
    np.testing.assert_array_equal(data.points[1, 0, :2], pts[1, 0, :2])


def test_yup_to_zup_undoes_pose2sims_zup2yup(rng):
    world = rng.normal(size=(5, 4, 3))
    written = world[..., [1, 2, 0]]  # Pose2Sim's zup2yup: X->Y, Y->Z, Z->X column order
    np.testing.assert_array_equal(pose2sim_yup_to_zup(written), world)
    data = parse_trc(trc_text(written, ["A", "B", "C", "D"]), z_up=True)
    np.testing.assert_allclose(data.points, world, rtol=1e-15)
    M = pose2sim_yup_to_zup(np.eye(3))  # the map is a proper rotation
    assert np.isclose(np.linalg.det(M), 1.0)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        pose2sim_yup_to_zup(np.zeros((3, 2)))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace("PathFileType", "Path"), "not a TRC file"),
        (lambda s: s.replace("\tm\t", "\tinch\t"), "Units 'inch' not supported"),
        (lambda s: s.replace("Units", "Unit"), "line 2 has no Units column"),
        (lambda s: s.replace("\t2\tm", "\t3\tm"), "header says 3 markers, line 4 names 2"),
        (lambda s: s.replace("50\t50\t2\t", "50\t50\t5\t"), "header says 5 frames, the file has 2 rows"),
        (lambda s: s.replace("Frame#", "Frame"), "line 4 must start with 'Frame#'"),
        (lambda s: s.rstrip("\n") + "\t1.0\n", "line 7 has 9 fields, expected 8"),
        (lambda s: s.replace("\t\t\tB", "\t\t\tA"), "marker names repeat"),
        (lambda s: s.rstrip("\n")[: s.rstrip("\n").rfind("\t")] + "\tabc\n", "line 7: 'abc' is not a number"),
        (lambda s: s.replace("\n1\t", "\n1.5\t"), "frame number '1.5' is not an integer"),
    ],
)
def test_malformed_files_are_refused_naming_the_problem(rng, edit, message):
    text = trc_text(rng.normal(size=(2, 2, 3)), ["A", "B"])
    parse_trc(text)
    with pytest.raises(FormatError, match=message):
        parse_trc(edit(text), source="x.trc")


def test_read_trc_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing\.trc: no such file"):
        read_trc(tmp_path / "missing.trc")
    (tmp_path / "bad.trc").write_text("hello\n")
    with pytest.raises(FormatError, match=r"bad.trc: not a TRC file"):
        read_trc(tmp_path / "bad.trc")


def test_reads_pose2sims_demo_output(shared_data):
    data = read_trc(shared_data / TRC)
    assert data.points.shape == (100, 21, 3) and data.data_rate == 60.0 and data.units == "m"
    assert data.markers[:3] == ("RHip", "RKnee", "RAnkle") and data.markers[-1] == "LWrist"
    assert data.frames.tolist() == list(range(1, 101))
    np.testing.assert_allclose(np.diff(data.times), 1 / 60)
    assert np.isfinite(data.points).all()
    # y is up in the file: head above hips above ankles, on every frame
    y = data.points[..., 1]
    head, hip, ankle = (data.markers.index(n) for n in ("Head", "RHip", "RAnkle"))
    assert np.all(y[:, head] > y[:, hip]) and np.all(y[:, hip] > y[:, ankle])
    z_up = read_trc(shared_data / TRC, z_up=True)
    z = z_up.points[..., 2]
    assert np.all(z[:, head] > z[:, hip]) and np.all(z[:, hip] > z[:, ankle])
    # a person balancing: head 1.2-2.0 m above the ankles, feet near the floor plane of the lab
    assert 1.2 < np.median(z[:, head] - z[:, ankle]) < 2.0
    assert abs(np.median(z[:, ankle])) < 0.3
