"""Calibration readers: VoxelPose vs 4D Association on Shelf, Panoptic remap, native round trip, errors."""
from __future__ import annotations

import json
import warnings

import cv2
import numpy as np
import pytest
import torch

from dispose.data.calibration import (
    PANOPTIC_SETUPS,
    load_calibration,
    read_4da_calibration,
    read_native_calibration,
    read_panoptic_calibration,
    read_voxelpose_calibration,
    write_native_calibration,
)
from dispose.errors import DisposeInputError

SHELF_SIZE = (1032, 776)


@pytest.fixture
def shelf_json(data_root):
    return data_root / "shelf" / "calibration_shelf.json"


def _shelf_volume_points(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([-2000.0, -2000.0, 0.0], dtype=torch.float64)
    hi = torch.tensor([2000.0, 2000.0, 2000.0], dtype=torch.float64)
    return lo + (hi - lo) * torch.rand(n, 3, generator=g, dtype=torch.float64)


def test_shelf_voxelpose_matches_4da(shelf_json, data_root):
    vp = read_voxelpose_calibration(shelf_json, image_size=SHELF_SIZE)
    fda = read_4da_calibration(data_root / "shelf" / "openpose_body25" / "calibration_4da.json")
    assert vp.names == fda.names == ("0", "1", "2", "3", "4")
    assert torch.equal(vp.image_size, fda.image_size)
    assert vp.image_size[0].tolist() == list(SHELF_SIZE)
    X = _shelf_volume_points(2000)
    uv_a, depth_a = vp.project(X)
    uv_b, _ = fda.project(X)
    seen = vp.inside_image(uv_a) & (depth_a > 0)
    assert seen.sum(dim=1).min() > 200  # every camera sees a good share of the volume
    err = (uv_a - uv_b).norm(dim=-1)[seen]
    assert float(err.max()) < 0.1
    # T is the camera centre: t = -R T
    T0 = torch.tensor(json.loads(shelf_json.read_text())["0"]["T"], dtype=torch.float64).reshape(3)
    assert torch.allclose(vp.centers()[0], T0, atol=1e-3)


def test_campus_loads(data_root):
    cams = load_calibration(data_root / "campus" / "calibration_campus.json", image_size=(360, 288))
    assert cams.num_views == 3
    assert cams.image_size.tolist() == [[360.0, 288.0]] * 3
    assert bool((cams.centers()[:, 2] > 1000).all())  # cameras above the ground, z up
    with pytest.warns(UserWarning, match="image size") as caught:
        guessed = read_voxelpose_calibration(data_root / "campus" / "calibration_campus.json")
    assert guessed.image_size.shape == (3, 2)
    # one warning naming every camera (not one per camera)
    assert [str(w.message).count("'") for w in caught if "image size" in str(w.message)] == [6]


def test_panoptic_setups_match_readme():
    assert PANOPTIC_SETUPS["CMU0"] == ("00_03", "00_06", "00_12", "00_13", "00_23")
    assert PANOPTIC_SETUPS["CMU0(7)"] == PANOPTIC_SETUPS["CMU0"] + ("00_10", "00_16")
    assert PANOPTIC_SETUPS["CMU0(3)"] == ("00_03", "00_06", "00_12")
    assert PANOPTIC_SETUPS["CMU1"] == ("00_01", "00_02", "00_03", "00_04", "00_06", "00_07", "00_10")
    assert PANOPTIC_SETUPS["CMU2"] == ("00_12", "00_16", "00_18", "00_19", "00_22", "00_23", "00_30")
    assert PANOPTIC_SETUPS["CMU3"] == ("00_10", "00_12", "00_16", "00_18")
    assert PANOPTIC_SETUPS["CMU4"] == ("00_06", "00_07", "00_10", "00_12")
    assert {len(PANOPTIC_SETUPS[f"CMU0({k})"]) for k in (3, 4, 5, 6, 7)} == {3, 4, 5, 6, 7}


def test_panoptic_remap_preserves_projection(data_root):
    seq = data_root / "panoptic" / "160906_band1"
    calib = seq / "calibration_160906_band1.json"
    zup = read_panoptic_calibration(calib, setup="CMU0")
    raw = read_panoptic_calibration(calib, setup="CMU0", z_up=False)
    assert zup.names == PANOPTIC_SETUPS["CMU0"]
    assert zup.image_size.tolist() == [[1920.0, 1080.0]] * 5
    body = json.loads((seq / "hdPose3d_stage1_coco19" / "body3DScene_00000169.json").read_text())["bodies"][0]
    X_cm = np.asarray(body["joints19"], dtype=np.float64).reshape(19, 4)[:15, :3]
    X_orig = torch.as_tensor(X_cm * 10)
    X_zup = torch.stack([X_orig[:, 0], X_orig[:, 2], -X_orig[:, 1]], dim=-1)  # (x, y, z) -> (x, z, -y)
    uv_zup, d_zup = zup.project(X_zup)
    uv_raw, d_raw = raw.project(X_orig)
    assert torch.allclose(uv_zup, uv_raw, atol=1e-6) and torch.allclose(d_zup, d_raw, atol=1e-6)
    # independent oracle: OpenCV on the file's raw cm values
    entry = next(c for c in json.loads(calib.read_text())["cameras"] if c["name"] == "00_03")
    uv_cv, _ = cv2.projectPoints(np.ascontiguousarray(X_cm), cv2.Rodrigues(np.asarray(entry["R"]))[0],
                                 np.asarray(entry["t"], dtype=np.float64), np.asarray(entry["K"], dtype=np.float64),
                                 np.asarray(entry["distCoef"], dtype=np.float64))
    assert np.abs(uv_zup[0].numpy() - uv_cv[:, 0]).max() < 1e-4
    # the dome's cameras are above the floor in the z-up world; people stand on z ~ 0
    assert bool((zup.centers()[:, 2] > 500).all())
    assert float(X_zup[2, 2]) > 500  # mid-hip height in mm


def test_native_round_trip_and_autodetect(tmp_path, shelf_json, data_root):
    cams = read_panoptic_calibration(data_root / "panoptic" / "160906_band2" / "calibration_160906_band2.json",
                                     setup="CMU1")
    path = tmp_path / "rig.json"
    write_native_calibration(cams, path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "dispose.cameras" and doc["units"] == "mm" and len(doc["cameras"]) == 7
    back = read_native_calibration(path)
    assert back.names == cams.names
    for a, b in ((back.K, cams.K), (back.R, cams.R), (back.t, cams.t), (back.dist, cams.dist),
                 (back.image_size, cams.image_size)):
        assert torch.allclose(a, b)
    assert load_calibration(path).names == cams.names
    assert load_calibration(shelf_json, image_size=SHELF_SIZE).num_views == 5
    assert load_calibration(data_root / "shelf" / "openpose_body25" / "calibration_4da.json").num_views == 5
    assert load_calibration(data_root / "panoptic" / "demo_cmu0_images" / "camera_parameters.json",
                            setup="CMU0").num_views == 5


def _edited(tmp_path, src, edit):
    data = json.loads(src.read_text())
    edit(data)
    out = tmp_path / "bad.json"
    out.write_text(json.dumps(data))
    return out


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["0"].__setitem__("R", [[1, 0, 0], [0, 1, 0]]), "0.R"),
    (lambda d: d["1"].__setitem__("T", [1.0, float("nan"), 2.0]), "1.T"),
    (lambda d: d["2"].__setitem__("R", [[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "2.R"),
    (lambda d: d["3"].pop("fx"), "3.fx"),
])
def test_voxelpose_errors_name_file_and_field(tmp_path, shelf_json, edit, field):
    bad = _edited(tmp_path, shelf_json, edit)
    with pytest.raises(DisposeInputError) as info:
        read_voxelpose_calibration(bad, image_size=SHELF_SIZE)
    assert "bad.json" in str(info.value) and field in str(info.value)


def test_lookup_errors(tmp_path, shelf_json, data_root):
    with pytest.raises(DisposeInputError, match="camera"):
        read_voxelpose_calibration(shelf_json, image_size=SHELF_SIZE, camera_ids=["0", "7"])
    panoptic = data_root / "panoptic" / "160906_band1" / "calibration_160906_band1.json"
    with pytest.raises(DisposeInputError, match="CMU9"):
        read_panoptic_calibration(panoptic, setup="CMU9")
    with pytest.raises(DisposeInputError, match="00_99"):
        read_panoptic_calibration(panoptic, cameras=["00_03", "00_99"])
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"foo": [1, 2, 3]}))
    with pytest.raises(DisposeInputError, match="unknown calibration format.*VoxelPose"):
        load_calibration(unknown)
    with pytest.raises(DisposeInputError, match="not found"):
        load_calibration(tmp_path / "missing.json")
    with pytest.raises(DisposeInputError, match="setup"):
        load_calibration(shelf_json, setup="CMU0")
    bad4da = _edited(tmp_path, data_root / "shelf" / "openpose_body25" / "calibration_4da.json",
                     lambda d: d["4"].__setitem__("RT", d["4"]["RT"][:9]))
    with pytest.raises(DisposeInputError, match="4.RT"):
        read_4da_calibration(bad4da)


def test_no_warning_with_explicit_size(shelf_json):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_voxelpose_calibration(shelf_json, image_size=[SHELF_SIZE] * 5)


def test_an_image_size_that_contradicts_the_files_width_height_is_refused(tmp_path, shelf_json):
    def add_size(d):
        for entry in d.values():
            entry.update(width=SHELF_SIZE[0], height=SHELF_SIZE[1])
    sized = _edited(tmp_path, shelf_json, add_size)
    cams = read_voxelpose_calibration(sized, image_size=SHELF_SIZE)  # the same size: fine
    assert cams.image_size[0].tolist() == list(SHELF_SIZE)
    with pytest.raises(DisposeInputError, match=r"1920x1080\) differs from the file's width/height \(1032x776"):
        read_voxelpose_calibration(sized, image_size=(1920, 1080))
    # a per-camera size that leaves out a camera with its own width/height: the file's size for it
    cams = read_voxelpose_calibration(sized, image_size={"0": SHELF_SIZE})
    assert cams.image_size.tolist() == [list(SHELF_SIZE)] * cams.num_views


def test_an_image_size_given_as_height_width_warns(tmp_path, data_root):
    """Panoptic HD cameras (1920x1080) written with [1080, 1920]: warned; Shelf's 4:3 images are too close to
    square for the test (their swapped size still puts the principal point near the centre)."""
    panoptic = data_root / "panoptic" / "160906_band1" / "calibration_160906_band1.json"
    cams = read_panoptic_calibration(panoptic, setup="CMU0")
    path = tmp_path / "rig.json"
    write_native_calibration(cams, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # [W, H] as written: no warning
        load_calibration(path)
    data = json.loads(path.read_text())
    for cam in data["cameras"]:
        cam["image_size"] = cam["image_size"][::-1]
    path.write_text(json.dumps(data))
    names = ", ".join(f"'{n}'" for n in cams.names)
    with pytest.warns(UserWarning, match=rf"camera\(s\) {names}: image_size .* given as \[height, width\]\?"):
        load_calibration(path)


@pytest.fixture
def native_json(tmp_path, shelf_json):
    path = tmp_path / "rig.json"
    write_native_calibration(read_voxelpose_calibration(shelf_json, image_size=SHELF_SIZE), path)
    return path


def _set(cam: int, key: str, value):
    return lambda d: d["cameras"][cam].__setitem__(key, value)


@pytest.mark.parametrize("edit, field, message", [
    (lambda d: d["cameras"][1]["K"][2].__setitem__(2, 2.0), "cameras[1].K", "not an intrinsic matrix"),
    (lambda d: d["cameras"][1]["K"][1].__setitem__(0, 5.0), "cameras[1].K", "not an intrinsic matrix"),
    (lambda d: d["cameras"][2]["K"][0].__setitem__(0, -1000.0), "cameras[2].K", "focal lengths must be positive"),
    (lambda d: d["cameras"][2]["K"][1].__setitem__(1, 0.0), "cameras[2].K", "focal lengths must be positive"),
    (_set(3, "image_size", [0, 776]), "cameras[3].image_size", "image size must be positive"),
    (_set(3, "image_size", [-1032, 776]), "cameras[3].image_size", "image size must be positive"),
    (_set(4, "name", "0"), "cameras", r"camera name\(s\) \['0'\] appear more than once"),
    (lambda d: d.pop("format"), "format", "not a 'dispose.cameras' file"),  # not taken for Panoptic
])
def test_native_errors_name_file_field_and_fix(tmp_path, native_json, edit, field, message):
    bad = _edited(tmp_path, native_json, edit)
    with pytest.raises(DisposeInputError, match=message) as info:
        load_calibration(bad)
    assert info.value.field == field and "bad.json" in str(info.value) and info.value.fix


def test_other_formats_share_the_checks(tmp_path, shelf_json, data_root):
    bad = _edited(tmp_path, shelf_json, lambda d: d["2"].__setitem__("fx", -5.0))
    with pytest.raises(DisposeInputError, match="focal lengths") as info:
        read_voxelpose_calibration(bad, image_size=SHELF_SIZE)
    assert info.value.field == "2.K"
    panoptic = data_root / "panoptic" / "160906_band1" / "calibration_160906_band1.json"
    dup = _edited(tmp_path, panoptic, lambda d: d["cameras"][1].__setitem__("name", d["cameras"][0]["name"]))
    with pytest.raises(DisposeInputError, match="more than once"):
        read_panoptic_calibration(dup)
    small = _edited(tmp_path, panoptic, lambda d: [c.__setitem__("resolution", [0, 1080]) for c in d["cameras"]])
    with pytest.raises(DisposeInputError) as info:
        read_panoptic_calibration(small, setup="CMU0")
    assert info.value.field == "cameras[00_03].resolution"


def test_translations_not_in_mm_warn(tmp_path, native_json):
    metres = _edited(tmp_path, native_json,
                     lambda d: [c.__setitem__("t", [x / 1000 for x in c["t"]]) for c in d["cameras"]])
    with pytest.warns(UserWarning, match="are the translations in metres"):
        load_calibration(metres)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_calibration(native_json)


@pytest.mark.parametrize("value, message", [
    ("-0.3 0.1 0.002 -0.001 0.004", "must be a list of numbers, got str"),
    ({"k1": -0.3}, "must be a list of numbers, got dict"),
    (None, "must be a list of numbers, got NoneType"),
    ([[-0.3, 0.1], [0.002, -0.001, 0.004]], "must be a flat list of numbers"),
    ([-0.3, 0.1, 0.0], "expected 0, 4, 5 or 8 coefficients, got 3"),
    ([-0.3, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0], "got 12 \\(thin-prism"),
    ([-0.3, float("nan"), 0.0, 0.0], "NaN"),
])
def test_malformed_distortion_names_file_field_and_fix(tmp_path, native_json, data_root, value, message):
    bad = _edited(tmp_path, native_json, _set(2, "dist", value))
    with pytest.raises(DisposeInputError, match=message) as info:
        load_calibration(bad)
    assert info.value.field == "cameras[2].dist" and info.value.fix
    fda = _edited(tmp_path, data_root / "shelf" / "openpose_body25" / "calibration_4da.json",
                  lambda d: d["2"].__setitem__("distCoeff", value))
    with pytest.raises(DisposeInputError, match=message) as info:
        read_4da_calibration(fda)
    assert info.value.field == "2.distCoeff"


def test_zero_thin_prism_terms_are_taken_and_nested_lists_flattened(tmp_path, native_json):
    d8 = [-0.3, 0.1, 0.002, -0.001, 0.004, 0.0, 0.0, 0.0]
    for value in (d8 + [0.0] * 6, [d8]):
        cams = load_calibration(_edited(tmp_path, native_json, _set(2, "dist", value)))
        assert cams.dist[2].tolist() == pytest.approx(d8)


@pytest.mark.parametrize("fmt, key", [("native", "distortion"), ("4da", "distCoef")])
def test_a_misnamed_distortion_field_warns(tmp_path, native_json, data_root, fmt, key):
    d5 = [-0.3, 0.1, 0.002, -0.001, 0.004]
    if fmt == "native":
        path = _edited(tmp_path, native_json, lambda d: (d["cameras"][2].pop("dist"), _set(2, key, d5)(d)))
    else:
        path = _edited(tmp_path, data_root / "shelf" / "openpose_body25" / "calibration_4da.json",
                       lambda d: (d["2"].pop("distCoeff", None), d["2"].__setitem__(key, d5)))
    with pytest.warns(UserWarning, match=f"camera '2' has no .* but a field '{key}'.*WITHOUT lens distortion"):
        cams = load_calibration(path)
    assert not cams.dist[2].any()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_calibration(native_json)  # the correctly named fields: no warning


def test_api_arguments_of_the_wrong_kind_are_clear_errors(tmp_path, shelf_json):
    """A fresh-user audit: a string of camera ids was split into characters; a malformed image_size or a
    Unicode digit key ended deep in numpy / int()."""
    with pytest.raises(DisposeInputError, match="list of camera names") as e:
        read_voxelpose_calibration(shelf_json, image_size=(1032, 776), camera_ids="01")
    assert e.value.fix == "pass a list, e.g. ['01']"
    for bad in ((1032, 776, 3), [(1032, 776)] * 3, "1032x776"):
        with pytest.raises(DisposeInputError, match="image_size") as e:
            read_voxelpose_calibration(shelf_json, image_size=bad)
        assert e.value.field == "image_size"
    assert read_voxelpose_calibration(shelf_json, image_size=[(1032, 776)] * 5).num_views == 5
    doc = json.loads(shelf_json.read_text())
    (tmp_path / "c.json").write_text(json.dumps({**doc, "\u00b2": doc["0"]}))
    cams = read_voxelpose_calibration(tmp_path / "c.json", image_size=(1032, 776))
    assert list(cams.names) == ["0", "1", "2", "3", "4", "\u00b2"]


@pytest.mark.parametrize("name", [None, "", " 00_03", "a,b", "sub/00_03"])
def test_camera_names_that_cannot_name_a_camera_are_refused(tmp_path, ring_cameras, name):
    """A missing name became 'None' (then "appears more than once" or "missing None.json"); others broke --cameras."""
    write_native_calibration(ring_cameras, tmp_path / "c.json")
    doc = json.loads((tmp_path / "c.json").read_text())
    doc["cameras"][1]["name"] = name
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match="cannot name a camera") as e:
        read_native_calibration(tmp_path / "c.json")
    assert e.value.field == "cameras[1].name"


@pytest.mark.parametrize("edit,field", [({"fx": "1063.5"}, "0.fx"), ({"k": ["0.1", 0, 0]}, "0.k"),
                                        ({"width": "1032", "height": 776}, "0.width/height"),
                                        ({"R": [[1, 0, 0], [0, 1, 0], [0, 0, True]]}, "0.R")])
def test_quoted_numbers_and_booleans_in_a_calibration_are_refused(tmp_path, shelf_json, edit, field):
    doc = json.loads(shelf_json.read_text())
    doc["0"] = {**doc["0"], **edit}
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match="expected numbers") as e:
        read_voxelpose_calibration(tmp_path / "c.json", image_size=None if "width" in edit else (1032, 776))
    assert e.value.field == field
