"""Calibrations of other tools: EasyMocap's intri.yml / extri.yml (OpenCV FileStorage YAML) and the TOML of
Anipose / aniposelib / Pose2Sim; the `dispose calibration` command that checks and converts them.

The files are written here by hand, as those tools write them (the oracle is the Cameras they came from)."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dispose.cli.main import main
from dispose.data.calibration import (CalibrationUnitsGuessedWarning, ImageSizeEstimatedWarning, calibration_files,
                                      calibration_format, calibration_stats, check_reader_options, load_calibration,
                                      read_easymocap_calibration, read_native_calibration, read_toml_calibration)
from dispose.data.opencv_yaml import read_opencv_yaml
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

DIST = (-0.2, 0.05, 0.001, -0.002, 0.01)


def _rig(n=3) -> Cameras:
    angles = torch.arange(n, dtype=torch.float64) * 2 * torch.pi / n
    eye = torch.stack([3000 * angles.cos(), 3000 * angles.sin(), torch.full((n,), 2500.0)], -1)
    cams = Cameras.from_lookat(eye, torch.tensor([[0.0, 0.0, 900.0]]).expand(n, 3), 1100.0, (1280, 720),
                               names=tuple(f"{i + 1:02d}" for i in range(n)))
    dist = torch.zeros(n, 8, dtype=torch.float64)
    dist[:, :5] = torch.tensor(DIST)
    return Cameras.create(cams.K, cams.R, cams.t, dist, cams.image_size, names=cams.names)


def _matrix(key: str, a) -> str:
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    data = ", ".join(f"{x:.17g}" for x in a.ravel())
    return f"{key}: !!opencv-matrix\n   rows: {a.shape[0]}\n   cols: {a.shape[1]}\n   dt: d\n   data: [ {data} ]\n"


def write_easymocap(cams: Cameras, folder, scale=1e-3, rvec=True, rot=True, sizes=True, quote=True):
    """intri.yml / extri.yml as EasyMocap's write_intri / write_extri (T in metres: ``scale`` per mm)."""
    folder.mkdir(parents=True, exist_ok=True)
    head = "%YAML:1.0\n---\nnames:\n" + "".join(f'   - "{n}"\n' if quote else f"   - {n}\n" for n in cams.names)
    intri, extri = head, head
    for v, n in enumerate(cams.names):
        intri += _matrix(f"K_{n}", cams.K[v]) + _matrix(f"dist_{n}", cams.dist[v, :5][None])
        if sizes:
            intri += f"H_{n}: {int(cams.image_size[v, 1])}\nW_{n}: {int(cams.image_size[v, 0])}\n"
        R = cams.R[v].numpy()
        if rvec:
            extri += _matrix(f"R_{n}", Rotation.from_matrix(R).as_rotvec()[:, None])
        if rot:
            extri += _matrix(f"Rot_{n}", R)
        extri += _matrix(f"T_{n}", cams.t[v].numpy()[:, None] * scale)
    (folder / "intri.yml").write_text(intri)
    (folder / "extri.yml").write_text(extri)
    return folder / "intri.yml"


def write_toml(cams: Cameras, path, scale=1e-3, matrix_rotation=False, extra=""):
    """A calibration.toml as aniposelib's CameraGroup.dump (Pose2Sim: the same, in metres)."""
    text = ""
    for v, n in enumerate(cams.names):
        R = cams.R[v].numpy()
        rot = R.tolist() if matrix_rotation else Rotation.from_matrix(R).as_rotvec().tolist()
        text += (f"[cam_{v}]\nname = \"{n}\"\nsize = [ {int(cams.image_size[v, 0])}, {int(cams.image_size[v, 1])},]\n"
                 f"matrix = {cams.K[v].tolist()}\ndistortions = {cams.dist[v, :5].tolist()}\nrotation = {rot}\n"
                 f"translation = {(cams.t[v].numpy() * scale).tolist()}\n{extra}\n")
    path.write_text(text + "[metadata]\nadjusted = false\nerror = 0.4\n")
    return path


def _same(a: Cameras, b: Cameras) -> None:
    assert a.names == b.names
    for field in ("K", "R", "dist", "image_size"):
        torch.testing.assert_close(getattr(a, field).double(), getattr(b, field).double(), atol=1e-9, rtol=0)
    torch.testing.assert_close(a.t.double(), b.t.double(), atol=1e-6, rtol=0)


# ----------------------------------------------------------------------------- EasyMocap
def test_easymocap_files_read_back_as_the_cameras_they_were_written_from(tmp_path):
    cams = _rig()
    intri = write_easymocap(cams, tmp_path / "calib")
    for given in (intri, tmp_path / "calib" / "extri.yml", tmp_path / "calib"):  # either file, or their folder
        assert calibration_format(given) == "easymocap"
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            _same(load_calibration(given), cams)
    # the rotation as a Rodrigues vector alone, or as the matrix alone
    _same(load_calibration(write_easymocap(cams, tmp_path / "rvec", rot=False)), cams)
    _same(load_calibration(write_easymocap(cams, tmp_path / "rot", rvec=False)), cams)
    # T in millimetres, with the option; a subset of cameras, in the order asked
    mm = load_calibration(write_easymocap(cams, tmp_path / "mm", scale=1.0), units="mm", camera_ids=["03", "01"])
    assert mm.names == ("03", "01")
    torch.testing.assert_close(mm.t, cams.t[[2, 0]])


def test_easymocap_names_stay_text_and_sizes_can_be_given_or_estimated(tmp_path):
    cams = _rig()
    intri = write_easymocap(cams, tmp_path / "c", quote=False, sizes=False)  # "- 01": YAML would read the number 1
    given = read_easymocap_calibration(intri, image_size=(1280, 720))
    _same(given, cams)
    with pytest.warns(ImageSizeEstimatedWarning, match="have no image size"):
        estimated = read_easymocap_calibration(intri)
    assert estimated.image_size.tolist() == [[1279, 719]] * 3  # twice the principal point (639.5, 359.5)
    with pytest.raises(DisposeInputError, match=r"differs from the file's W_/H_ \(1280x720"):
        read_easymocap_calibration(write_easymocap(cams, tmp_path / "s"), image_size=(1920, 1080))


def test_easymocap_mistakes_are_errors_naming_the_file_and_field(tmp_path, capsys):
    cams = _rig()
    intri = write_easymocap(cams, tmp_path / "a")
    (tmp_path / "a" / "extri.yml").unlink()
    with pytest.raises(DisposeInputError, match="extri.yml is missing"):
        load_calibration(intri)
    intri = write_easymocap(cams, tmp_path / "b")
    text = (tmp_path / "b" / "extri.yml").read_text()
    (tmp_path / "b" / "extri.yml").write_text(text.replace("T_02:", "X_02:"))
    # intri.yml of every camera, extri.yml of some (a real EasyMocap folder: 32 and 11): refused, naming the way out
    with pytest.raises(DisposeInputError, match="field 'T_02': camera\\(s\\) '02' have no extrinsics") as e:
        load_calibration(intri)
    assert e.value.file.endswith("extri.yml") and "--cameras 01,03" in e.value.fix
    assert load_calibration(intri, camera_ids=["03", "01"]).names == ("03", "01")
    with pytest.raises(DisposeInputError, match="'02' have no extrinsics"):
        load_calibration(intri, camera_ids=["02", "03"])
    # ... which works on the command line: the reader reads only those, and index-named detection files
    # (0.json, 2.json) keep the cameras' places in intri.yml's list
    from dispose.data.recording import recording_cameras
    chosen, view_ids, _ = recording_cameras(intri, cameras=("01", "03"))
    assert chosen.names == ("01", "03") and view_ids == [0, 2]
    assert main(["calibration", str(intri), "--cameras", "01,03"]) == 0
    # --cameras mistakes are named as for every format (checked against intri.yml's list before reading)
    for cameras, message in (("01", "--cameras 01 leaves one camera"), ("01,01", "listed more than once"),
                             ("01,zz", "cameras ['zz'] are not in the calibration")):
        assert main(["calibration", str(intri), "--cameras", cameras]) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(DisposeInputError, match="image_size lists 2 sizes for the 3 cameras of intri.yml"):
        load_calibration(intri, camera_ids=["01", "03"], image_size=[[640, 480], [1920, 1080]])
    with pytest.raises(DisposeInputError, match="calibration file not found"):
        load_calibration(tmp_path / "nowhere" / "intri.yml")
    # the rotation vector of camera 01 given for 02 while Rot_02 stays: the two disagree
    def rvec(v):
        return Rotation.from_matrix(cams.R[v].numpy()).as_rotvec()[:, None]
    assert _matrix("R_02", rvec(1)) in text
    (tmp_path / "b" / "extri.yml").write_text(text.replace(_matrix("R_02", rvec(1)), _matrix("R_02", rvec(0))))
    with pytest.raises(DisposeInputError, match="R_02 and the matrix Rot_02 differ"):
        load_calibration(intri)
    (tmp_path / "b" / "extri.yml").write_text(text + "T_01: [1, 2, 3]\n")
    with pytest.raises(DisposeInputError, match="gives the key 'T_01' twice"):
        load_calibration(intri)
    (tmp_path / "b" / "extri.yml").write_text(text)
    (tmp_path / "b" / "intri.yml").write_text(intri.read_text().replace("names:", "cams:"))
    with pytest.raises(DisposeInputError, match="field 'names': missing camera list"):
        load_calibration(intri)
    with pytest.raises(DisposeInputError, match="unknown length unit 'inch'"):
        read_easymocap_calibration(write_easymocap(cams, tmp_path / "u"), units="inch")
    (tmp_path / "bad").mkdir()
    bad = write_easymocap(cams, tmp_path / "bad")
    bad.write_text(bad.read_text().replace("dt: d\n   data: [ 1100", "dt: d\n   data: [ 1100, 7"))
    with pytest.raises(DisposeInputError, match="holds 10 numbers for a matrix of shape \\(3, 3\\)"):
        load_calibration(bad)


def test_easymocap_variants_of_other_writers(tmp_path):
    cams = _rig()
    # EasyVolcap and newer EasyMocap writers name the distortion D_<name> (5 x 1) and write H_ / W_ as floats
    intri = write_easymocap(cams, tmp_path / "d")
    text = intri.read_text().replace("dist_", "D_").replace("H_01: 720", "H_01: 720.0000000000")
    intri.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _same(load_calibration(intri), cams)
    intri.write_text(text.replace("D_02", "distortion_02"))  # a key dispose does not read: warned, not dropped silently
    with pytest.warns(UserWarning, match="camera '02' has no dist_02 / D_02 but a key 'distortion_02'"):
        assert not load_calibration(intri).dist[1].any()
    # the .yaml spelling; line endings of EasyMocap's writer (it opens files with "%YAML:1.0\r\n")
    folder = tmp_path / "yaml"
    write_easymocap(cams, folder)
    for stem in ("intri", "extri"):
        (folder / f"{stem}.yml").rename(folder / f"{stem}.yaml")
        path = folder / f"{stem}.yaml"
        path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    _same(load_calibration(folder / "extri.yaml"), cams)
    _same(load_calibration(folder), cams)
    renamed = tmp_path / "other"
    write_easymocap(cams, renamed)
    (renamed / "intri.yml").rename(renamed / "camera.yml")
    with pytest.raises(DisposeInputError, match="the pair intri.yml \\+ extri.yml, and this file has another name"):
        load_calibration(renamed / "camera.yml")
    single = tmp_path / "single" / "intri.yml"  # OpenCV's calibration sample: camera_matrix, no names
    single.parent.mkdir()
    single.write_text("%YAML:1.0\n---\n" + _matrix("camera_matrix", cams.K[0]))
    (single.parent / "extri.yml").write_text("%YAML:1.0\n---\n")
    with pytest.raises(DisposeInputError, match="no EasyMocap file"):
        load_calibration(single)


def test_opencv_yaml_reader_takes_nd_matrices_and_refuses_malformed_files(tmp_path):
    path = tmp_path / "m.yml"
    path.write_text("%YAML:1.0\n---\nA: !!opencv-nd-matrix\n   sizes: [ 2, 1, 2 ]\n   dt: f\n   data: [ 1, 2, 3, .Nan ]\n"
                    "s: 01\n")
    doc = read_opencv_yaml(path)
    assert doc["A"].shape == (2, 1, 2) and np.isnan(doc["A"][1, 0, 1]) and doc["s"] == "01"
    path.write_text("%YAML:1.0\nA: [1, 2\n")
    with pytest.raises(DisposeInputError, match="invalid YAML at line"):
        read_opencv_yaml(path)
    path.write_text("%YAML:1.0\n---\nA: !!opencv-matrix\n   rows: 1\n   dt: d\n   data: [ 1 ]\n")
    with pytest.raises(DisposeInputError, match="field 'A': matrix without cols"):
        read_opencv_yaml(path)
    path.write_text("%YAML:1.0\n---\nA: !!opencv-matrix\n   rows: 1\n   cols: 1\n   dt: d\n   data: [ one ]\n")
    with pytest.raises(DisposeInputError, match="expected a number, got 'one'"):
        read_opencv_yaml(path)
    with pytest.raises(DisposeInputError, match="file not found"):
        read_opencv_yaml(tmp_path / "none.yml")


# ----------------------------------------------------------------------------- Anipose / Pose2Sim TOML
def test_toml_files_read_back_with_their_units(tmp_path):
    cams = _rig()
    metres = write_toml(cams, tmp_path / "calibration.toml")
    assert calibration_format(metres) == "toml"
    for units, scale in (("m", 1e-3), ("cm", 0.1), ("mm", 1.0)):
        path = write_toml(cams, tmp_path / f"{units}.toml", scale=scale)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            _same(load_calibration(path, units=units), cams)
    _same(read_toml_calibration(write_toml(cams, tmp_path / "R.toml", matrix_rotation=True), units="m"), cams)
    assert read_toml_calibration(metres, camera_ids=["02"], units="m").names == ("02",)


def test_toml_units_are_guessed_from_the_rig_size_with_a_warning(tmp_path):
    cams = _rig()  # the centres span 5196 mm
    with pytest.warns(CalibrationUnitsGuessedWarning, match="up to 5.196 units apart, so it is read in metres"):
        _same(load_calibration(write_toml(cams, tmp_path / "m.toml")), cams)
    with pytest.warns(CalibrationUnitsGuessedWarning, match="up to 5196 units apart, so it is read in millimetres"):
        _same(load_calibration(write_toml(cams, tmp_path / "mm.toml", scale=1.0)), cams)


def test_toml_mistakes_are_errors_naming_the_file_and_field(tmp_path):
    cams = _rig()
    with pytest.raises(DisposeInputError, match="fisheye camera, which dispose does not model") as e:
        read_toml_calibration(write_toml(cams, tmp_path / "f.toml", extra="fisheye = true\n"), units="m")
    assert e.value.field == "cam_0.fisheye"
    read_toml_calibration(write_toml(cams, tmp_path / "p.toml", extra="fisheye = false\n"), units="m")  # Pose2Sim
    path = write_toml(cams, tmp_path / "t.toml")
    path.write_text(path.read_text().replace("translation = [", 'translation = ["0.1", '))
    with pytest.raises(DisposeInputError, match="field 'cam_0.translation': expected numbers, got '0.1'"):
        read_toml_calibration(path, units="m")
    path.write_text("[cam_0\nname = 1")
    with pytest.raises(DisposeInputError, match="not valid TOML"):
        load_calibration(path)
    path.write_text("[metadata]\nerror = 1\n")
    with pytest.raises(DisposeInputError, match="no camera tables"):
        load_calibration(path)
    with warnings.catch_warnings():  # (not a rig: its warnings)
        warnings.simplefilter("ignore")
        cams0 = Cameras.create(cams.K, torch.eye(3).expand(3, 3, 3), torch.zeros(3, 3), cams.dist, cams.image_size,
                               names=cams.names)  # Pose2Sim's intrinsics-only file: every rotation and translation 0
    with pytest.raises(DisposeInputError, match="every camera has the same pose \\(R and t, all zero\\): the file "
                                                "holds intrinsics only"):
        read_toml_calibration(write_toml(cams0, tmp_path / "i.toml"), units="m")
    path = write_toml(cams, tmp_path / "r.toml")
    path.write_text(path.read_text().replace("rotation = [", "rotation = [ 0.0,", 1))
    with pytest.raises(DisposeInputError, match="rotation vector \\(3 numbers\\) or a 3 x 3 matrix, got 4"):
        read_toml_calibration(path, units="m")


# ----------------------------------------------------------------------------- shared: options, fingerprints
def test_units_apply_only_to_formats_without_one_and_both_easymocap_files_are_fingerprinted(tmp_path):
    from dispose.data.calibration import write_native_calibration
    cams = _rig()
    write_native_calibration(cams, tmp_path / "native.json")
    with pytest.raises(DisposeInputError, match="--units does not apply to a native calibration"):
        check_reader_options(tmp_path / "native.json", {"units": "m"})
    intri = write_easymocap(cams, tmp_path / "em")
    check_reader_options(intri, {"units": "m", "image_size": (1, 1)})
    assert [f.name for f in calibration_files(intri)] == ["intri.yml", "extri.yml"]
    assert [s[0] for s in calibration_stats(intri, "calibration")] == ["calibration", "calibration+extri.yml"]
    assert [s[0] for s in calibration_stats(tmp_path / "native.json", "c")] == ["c"]


def test_predict_reads_an_easymocap_calibration_and_sees_its_extrinsics_change(tmp_path, capsys):
    from test_training_recording import _recording
    calib, dets = _recording(tmp_path, frames=3)
    cams = read_native_calibration(calib)
    intri = write_easymocap(cams, tmp_path / "em")
    args = ["predict", "--calibration", str(intri), "--detections", str(dets), "--method", "mvpose"]
    assert main(args + ["--out", str(tmp_path / "em.json")]) == 0
    assert main(["predict", "--calibration", str(calib), "--detections", str(dets), "--method", "mvpose",
                 "--out", str(tmp_path / "native.json")]) == 0
    ours, native = (json.loads((tmp_path / f).read_text())["frames"] for f in ("em.json", "native.json"))
    assert [len(f["people"]) for f in ours] == [len(f["people"]) for f in native] == [2, 2, 2]
    for a, b in zip(ours, native):
        ja = np.array([[j or [np.nan] * 3 for j in p["joints"]] for p in a["people"]], dtype=float)
        jb = np.array([[j or [np.nan] * 3 for j in p["joints"]] for p in b["people"]], dtype=float)
        np.testing.assert_allclose(ja, jb, atol=0.05)  # T written in metres to 17 digits
    from dispose.cli.predict import run_settings
    import argparse
    ns = argparse.Namespace(calibration=str(intri), detections=str(dets), image_size=None, checkpoint=None,
                            stage2_checkpoint=None, precision="float32", min_score=0.0, setup=None, first_frame=0)
    before = run_settings(ns, cams, None)["calibration_file"]
    extri = tmp_path / "em" / "extri.yml"
    extri.write_text(extri.read_text() + "\n")
    assert run_settings(ns, cams, None)["calibration_file"] != before  # a resume notices the changed extri.yml


# ----------------------------------------------------------------------------- dispose calibration
def test_calibration_command_prints_the_rig_and_converts_to_native(tmp_path, capsys):
    cams = _rig()
    toml = write_toml(cams, tmp_path / "calibration.toml", scale=0.1)
    out = tmp_path / "cams.json"
    assert main(["calibration", str(toml), "--units", "cm", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 cameras; the centres span 5196 mm; the optical axes pass closest to (0, 0, 900) mm" in text
    assert "1280 x 720" in text and "NO" not in text and "wrote" in text
    _same(read_native_calibration(out), cams)
    # one camera of five given camera-to-world (R^T and its centre): it looks away, and the summary says so
    # (a whole rig given so puts every centre in one point, which reading the file already warns about)
    cams = _rig(5)
    R, t = cams.R.clone(), cams.t.clone()
    R[0], t[0] = cams.R[0].T, cams.centers()[0]
    flipped = Cameras.create(cams.K, R, t, cams.dist, cams.image_size, names=cams.names)
    write_toml(flipped, tmp_path / "flipped.toml")
    assert main(["calibration", str(tmp_path / "flipped.toml"), "--units", "m"]) == 0
    text = capsys.readouterr().out
    assert "note: camera(s) 01 do not see that point" in text and "world-to-camera" in text
    assert main(["calibration", str(tmp_path / "native.json")]) == 2
    assert "calibration file not found" in capsys.readouterr().err
    assert main(["calibration", str(out), "--units", "m"]) == 2
    assert "--units does not apply to a native calibration" in capsys.readouterr().err


def test_levelling_turns_a_tilted_world_z_up(tmp_path, capsys):
    """Anipose / FreeMoCap / SLEAP worlds are the first camera's frame (y down): --level makes z up again."""
    from dispose.geometry.cameras import mean_image_up
    from dispose.geometry.rig import level_rotation
    for n in (5, 3):  # rings of five and of three cameras (x axes apart)
        cams = _rig(n)
        tilt = torch.from_numpy(Rotation.from_euler("xyz", [100, 20, -30], degrees=True).as_matrix())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the tilted world warns that it is not z up
            tilted = cams.with_world_rotation(tilt)
        levelled = tilted.with_world_rotation(level_rotation(tilted.R))
        up = mean_image_up(levelled.R)
        assert float(up[2]) > 0.85 and float(up[:2].norm()) < 1e-9  # images upright again
        assert float(levelled.R[:, 0, 2].abs().max()) < 1e-9  # every camera's x axis horizontal
        point = torch.tensor([[300.0, -200.0, 1000.0]], dtype=torch.float64)  # projections unchanged: Q X in the new
        Q = level_rotation(tilted.R)
        torch.testing.assert_close(levelled.project(point @ Q.T)[0], tilted.project(point)[0])
    same = _rig(3)
    assert torch.allclose(level_rotation(same.R), torch.eye(3, dtype=torch.float64), atol=1e-12)
    write_toml(tilted, tmp_path / "tilted.toml")
    assert main(["calibration", str(tmp_path / "tilted.toml"), "--units", "m"]) == 0
    err = capsys.readouterr().err
    assert "not along +z" in err and "`dispose calibration FILE --level --out calib.json` does it" in err
    assert main(["calibration", str(tmp_path / "tilted.toml"), "--units", "m", "--level", "--out",
                 str(tmp_path / "level.json")]) == 0
    assert "levelled: the world turned by" in capsys.readouterr().out
    stored = json.loads((tmp_path / "level.json").read_text())["levelled"]  # how to undo it
    torch.testing.assert_close(torch.tensor(stored["rotation"], dtype=torch.float64), level_rotation(tilted.R))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # z up now: no warning
        read_native_calibration(tmp_path / "level.json")


def test_rigs_whose_orientation_or_axes_say_little(tmp_path, capsys):
    """A wall of cameras facing one way: --level is refused (their pitch cannot be told from a tilted world);
    two cameras facing each other: no common point (the axes lie on one line), no traceback."""
    from dispose.geometry.rig import LevelingError, common_point, level_rotation
    eye = torch.tensor([[x, -4000.0, 2500.0] for x in (-1500.0, 0.0, 1500.0)], dtype=torch.float64)
    wall = Cameras.from_lookat(eye, eye + torch.tensor([0.0, 4000.0, -2300.0], dtype=torch.float64), 1000.0,
                               (1280, 720), names=("a", "b", "c"))  # pitched 30 deg down, in a z-up world
    with pytest.raises(LevelingError, match="near-parallel"):
        level_rotation(wall.R)
    write_toml(wall, tmp_path / "wall.toml")
    assert main(["calibration", str(tmp_path / "wall.toml"), "--units", "m", "--level"]) == 2
    assert "field '--level'" in capsys.readouterr().err
    facing = Cameras.from_lookat(torch.tensor([[-3000.0, 0.0, 1500.0], [3000.0, 0.0, 1500.0]], dtype=torch.float64),
                                 torch.tensor([[0.0, 0.0, 1500.0]] * 2, dtype=torch.float64), 1000.0, (1280, 720),
                                 names=("w", "e"))
    assert common_point(facing) is None
    write_toml(facing, tmp_path / "facing.toml")
    assert main(["calibration", str(tmp_path / "facing.toml"), "--units", "m"]) == 0
    assert "near-parallel (no common point)" in capsys.readouterr().out


def test_the_command_line_names_every_calibration_format():
    """cli.main keeps a literal list (no torch import for --help): it must name every reader's format."""
    from dispose.cli.main import CALIBRATION_KINDS
    from dispose.data.calibration import CALIBRATION_FORMATS
    words = {"native": "native", "voxelpose": "VoxelPose", "panoptic": "Panoptic", "4da": "4D Association",
             "easymocap": "EasyMocap", "toml": "TOML"}
    assert set(words) == set(CALIBRATION_FORMATS)
    assert all(w in CALIBRATION_KINDS for w in words.values())
