"""Cameras: projection and back-projection against OpenCV, centres, masks, construction."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dispose.errors import ShapeError
from dispose.geometry import Cameras
from dispose.geometry.cameras import ImageSizeEstimatedWarning

DIST = np.array([-0.25, 0.12, 1e-3, -5e-4, -0.02, 0.01, 0.005, 0.002])  # k1 k2 p1 p2 k3 k4 k5 k6


def _rig(dist=DIST) -> Cameras:
    eye = torch.tensor([[4000.0, 0, 1500], [0, 4000, 1800], [-4000, 500, 1200]], dtype=torch.float64)
    cams = Cameras.from_lookat(eye, torch.tensor([[0.0, 0, 1000]]).expand(3, 3), 1100.0, (1280, 960))
    return Cameras(K=cams.K, R=cams.R, t=cams.t, dist=torch.as_tensor(dist).expand(3, 8).clone(),
                   image_size=cams.image_size, names=("a", "b", "c"))


def _points(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return torch.as_tensor(rng.uniform([-1000, -1000, 0], [1000, 1000, 2000], (n, 3)))


def test_projection_matches_opencv_with_rational_distortion():
    cams, X = _rig(), _points()
    uv, depth = cams.project(X)
    for v in range(3):
        rvec, _ = cv2.Rodrigues(cams.R[v].numpy())
        ref, _ = cv2.projectPoints(X.numpy(), rvec, cams.t[v].numpy(), cams.K[v].numpy(), cams.dist[v].numpy())
        assert np.abs(uv[v].numpy() - ref[:, 0]).max() < 1e-6
    assert (depth > 0).all()


def test_undistortion_matches_opencv_and_inverts_projection():
    cams, X = _rig(), _points()
    uv, _ = cams.project(X)
    xy = cams.pixels_to_normalized(uv)
    for v in range(3):
        ref = cv2.undistortPointsIter(uv[v].numpy()[:, None], cams.K[v].numpy(), cams.dist[v].numpy(), np.eye(3),
                                      np.eye(3), (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))[:, 0]
        assert np.abs(xy[v].numpy() - ref).max() < 1e-6
    # the ray through each projection passes through the point
    d = cams.pixels_to_rays(uv)
    C = cams.centers()
    w = (X[None] - C[:, None])
    off = w - (w * d).sum(-1, keepdim=True) * d
    assert off.norm(dim=-1).max() < 1e-3  # mm
    # undistort_pixels is what the same camera without distortion sees
    plain = Cameras(K=cams.K, R=cams.R, t=cams.t, dist=torch.zeros(3, 8, dtype=torch.float64),
                    image_size=cams.image_size)
    assert torch.allclose(cams.undistort_pixels(uv), plain.project(X)[0], atol=1e-5)


def test_centers_lookat_and_projection_matrices():
    cams = _rig(np.zeros(8))
    assert torch.allclose(cams.centers(), torch.tensor([[4000.0, 0, 1500], [0, 4000, 1800], [-4000, 500, 1200]],
                                                       dtype=torch.float64), atol=1e-9)
    uv, _ = cams.project(torch.tensor([[0.0, 0, 1000]]))
    centre = (cams.image_size - 1) / 2
    assert torch.allclose(uv[:, 0], centre, atol=1e-9)  # every camera looks at the target
    X = _points(5)
    P = cams.projection_matrices()
    h = torch.einsum("vij,pj->vpi", P, torch.cat([X, torch.ones(5, 1, dtype=X.dtype)], -1))
    assert torch.allclose(h[..., :2] / h[..., 2:], cams.project(X)[0], atol=1e-8)
    assert torch.allclose(cams.R @ cams.R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(3, 3, 3))


def test_visibility_mask_behind_and_outside():
    cams = _rig(np.zeros(8))
    X = torch.tensor([[0.0, 0, 1000], [8000.0, 0, 1500], [0, 0, 1e5]])
    vis = cams.visible_mask(X)
    assert vis[:, 0].all()
    assert not vis[0, 1]  # behind camera 0 (which sits at x = 4000 looking at -x)
    assert not vis[:, 2].any()  # far above: outside every image


def test_batch_shapes_subset_and_dtype():
    cams = _rig()
    X = _points(12).reshape(3, 4, 3)
    uv, depth = cams.project(X)
    assert uv.shape == (3, 3, 4, 2) and depth.shape == (3, 3, 4)
    uv_pv, _ = cams.project_per_view(X)
    assert torch.allclose(uv_pv[1], uv[1, 1])
    sub = cams.subset([2, 0])
    assert sub.names == ("c", "a") and torch.allclose(sub.project(X)[0][0], uv[2])
    f32 = cams.to(dtype=torch.float32)
    assert f32.K.dtype == torch.float32 and torch.allclose(f32.project(X.float())[0], uv.float(), atol=1e-2)


def test_projection_is_differentiable():
    cams = _rig()
    X = _points(4).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: cams.project(p)[0], (X,), eps=1e-4, atol=1e-4)


def test_bad_shapes_are_reported():
    cams = _rig()
    with pytest.raises(ShapeError, match="K"):
        Cameras(K=cams.K[:, :2], R=cams.R, t=cams.t, dist=cams.dist, image_size=cams.image_size)
    with pytest.raises(ShapeError, match="t"):
        Cameras(K=cams.K, R=cams.R, t=cams.t[:2], dist=cams.dist, image_size=cams.image_size)
    with pytest.raises(ValueError, match="coefficients"):
        Cameras.create(cams.K, cams.R, cams.t, dist=np.zeros((3, 6)))


def test_create_maps_five_coefficients():
    cams = _rig()
    c5 = Cameras.create(cams.K, cams.R, cams.t, dist=cams.dist[:, :5], image_size=cams.image_size)
    assert torch.equal(c5.dist[:, :5], cams.dist[:, :5]) and (c5.dist[:, 5:] == 0).all()


def _rig_arrays(V=3):
    cams = Cameras.from_lookat(eye=torch.tensor([[3000.0 * np.cos(a), 3000.0 * np.sin(a), 1500.0]
                                                 for a in np.linspace(0, 2 * np.pi, V, endpoint=False)]),
                               target=torch.zeros(V, 3), focal=1000.0, image_size=(1000, 800))
    return cams.K.numpy(), cams.R.numpy(), cams.t.numpy()


def test_create_checks_arrays_like_the_calibration_readers():
    import warnings
    from dispose.errors import DisposeInputError
    K, R, t = _rig_arrays(4)
    good = Cameras.create(K, R, t[..., None], image_size=(1000, 800))  # (V, 3, 1) t and one size for all
    assert good.t.shape == (4, 3) and good.image_size.tolist() == [[1000.0, 800.0]] * 4
    cases = [
        (dict(K=K[0]), "K has shape (3, 3), expected (V, 3, 3)", "K"),
        (dict(R=R.transpose(1, 2, 0)), "R has shape", "R"),
        (dict(R=R * 1.1), "camera '0': R is not a rotation", "R[0]"),
        (dict(t=t.T), "t has shape (3, 4), expected (V, 3)", "t"),
        (dict(R=np.stack([R[0], -R[1], R[2], R[3]])), "camera '1': R is not a rotation", "R[1]"),
        (dict(K=np.where(np.arange(4)[:, None, None] == 1, np.nan, K)), "camera '1': K contains NaN", "K[1]"),
        (dict(t=np.where(np.arange(4)[:, None] == 2, 1e300, t)), "camera '2': t holds a value beyond 1e\\+09 mm",
         "t[2]"),
        (dict(K=K * np.where(np.arange(4)[:, None, None] == 3, [[1e300, 1, 1], [1, 1e300, 1], [1, 1, 1]], 1)),
         "camera '3': K holds a value beyond", "K[3]"),
        (dict(K=K.transpose(0, 2, 1)), "K is not an intrinsic matrix", "K[0]"),
        (dict(K=K * np.array([-1.0, 1.0, 1.0])[None, :, None]), "focal lengths must be positive", "K[0]"),
        (dict(t=np.full((4, 3), np.inf)), "t contains NaN or inf", "t[0]"),
    ]
    for change, message, field in cases:
        args = {"K": K, "R": R, "t": t, **change}
        with pytest.raises(DisposeInputError, match=message.replace("(", r"\(").replace(")", r"\)")) as e:
            Cameras.create(**args)
        assert e.value.field == field, (message, e.value.field)
    with pytest.warns(UserWarning, match="metres or centimetres"):
        Cameras.create(K, R, t / 1000.0)
    with pytest.raises(DisposeInputError, match="not a torch tensor"):
        Cameras(K=K, R=R, t=t, dist=np.zeros((4, 8)), image_size=np.ones((4, 2)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(torch.as_tensor(K), R.tolist(), t.astype(np.float32), image_size=[1000, 800])  # any array-like
    with pytest.warns(ImageSizeEstimatedWarning, match=r"no image size given: taken as twice the principal point "
                                                        r"\(\d+x\d+ for the first camera\)"):
        assert Cameras.create(K, R, t).image_size[0].tolist() == [round(2 * K[0, 0, 2]), round(2 * K[0, 1, 2])]
    Kc = K.copy()
    Kc[:, 0, 2], Kc[:, 1, 2] = 960.0, 540.0
    with pytest.warns(UserWarning, match=r"camera\(s\) '0', '1', '2', '3': image_size \(e.g. \[1080, 1920\] of "
                                         r"'0'\).*given as \[height, width\]"):
        Cameras.create(Kc, R, t, image_size=(1080, 1920))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(Kc, R, t, image_size=(1920, 1080))


def test_create_broadcasts_one_distortion_and_checks_names():
    from dispose.errors import DisposeInputError
    K, R, t = _rig_arrays(4)
    cams = Cameras.create(K, R, t, dist=np.array([0.1, 0.0, 0.0, 0.0, 0.0]))
    assert cams.dist.shape == (4, 8) and cams.dist[:, 0].tolist() == [0.1] * 4
    with pytest.raises(DisposeInputError, match="dist has shape") as e:
        Cameras.create(K, R, t, dist=np.zeros((4, 6)))
    assert e.value.field == "dist"
    for names, message in ((["a", "b"], "2 names for 4 cameras"), ("abcd", "a string for 4 cameras")):
        with pytest.raises(DisposeInputError, match=message) as e:
            Cameras.create(K, R, t, names=names)
        assert e.value.field == "names"


@pytest.mark.parametrize("world", ["y up", "z down"])
def test_a_world_that_is_not_z_up_warns(world):
    import warnings
    from ring_rigs import ring_cams
    cams = ring_cams(4)
    # world' = M world: y up maps z to y, z down turns the world over; x_cam = R M^T X' + t
    M = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]] if world == "y up" else [[1.0, 0, 0], [0, -1, 0], [0, 0, -1]],
                     dtype=torch.float64)
    with pytest.warns(UserWarning, match="not along \\+z: dispose expects a z-up world"):
        Cameras.create(cams.K, cams.R @ M.T, cams.t, None, image_size=cams.image_size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(cams.K, cams.R, cams.t, None, image_size=cams.image_size)


def test_cameras_looking_down_steeply_from_one_side_do_not_warn():
    import warnings
    eye = torch.tensor([[-4000.0, -500.0, 6000.0], [-4000.0, 500.0, 6000.0]], dtype=torch.float64)
    target = torch.tensor([[-2500.0, 0.0, 0.0]], dtype=torch.float64).expand(2, 3)  # ~76 degrees down
    cams = Cameras.from_lookat(eye, target, 1000.0, (1000, 800))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(cams.K, cams.R, cams.t, None, image_size=cams.image_size)


@pytest.mark.parametrize("world", ["z up", "y up"])
def test_ceiling_cameras_looking_straight_down_warn_only_in_a_world_that_is_not_z_up(world):
    """Four ceiling cameras with the same yaw: their image-up vectors agree but are horizontal. In a z-up world
    (optical axes along -z) that is no sign of a wrong world; in a y-up one the axes are along -y and it is."""
    import warnings
    R = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=torch.float64).expand(4, 3, 3)
    C = torch.tensor([[-1000.0, -1000, 3000], [1000, -1000, 3000], [-1000, 1000, 3000], [1000, 1000, 3000]],
                     dtype=torch.float64)
    if world == "y up":  # world' = M world, M maps z to y
        M = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=torch.float64)
        R, C = R @ M.T, C @ M.T
    t = -torch.einsum("vij,vj->vi", R, C)
    K = torch.tensor([[1000.0, 0, 500], [0, 1000, 400], [0, 0, 1]], dtype=torch.float64).expand(4, 3, 3)
    if world == "y up":
        with pytest.warns(UserWarning, match="not along \\+z"):
            Cameras.create(K, R, t, None, image_size=(1000, 800))
        return
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(K, R, t, None, image_size=(1000, 800))


def test_create_takes_reversed_arrays_and_refuses_complex_or_empty_input():
    from dispose.errors import DisposeInputError
    K = np.array([[[1000.0, 0, 500], [0, 1000.0, 400], [0, 0, 1]]] * 2)
    R = np.stack([np.eye(3)] * 2)
    t = np.array([[0, 0, 4000.0], [1000, 0, 4000.0]])
    with pytest.warns(UserWarning, match="z-up"):  # these cameras look along +z
        cams = Cameras.create(K, R, t, None, image_size=np.array([[800, 1000]] * 2)[:, ::-1])  # negative strides
        assert cams.image_size[0].tolist() == [1000, 800]
        with pytest.raises(DisposeInputError, match="K is not numeric \\(complex"):
            Cameras.create(K.astype(complex), R, t, None)
        with pytest.raises(DisposeInputError, match="dist has shape \\(3,\\)"):
            Cameras.create(K, R, t, np.zeros(3))
    with pytest.raises(DisposeInputError, match="no camera"):
        Cameras.create(np.zeros((0, 3, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), None, image_size=np.zeros((0, 2)))


def test_create_refuses_repeated_camera_names():
    from dispose.errors import DisposeInputError
    from ring_rigs import ring_cams
    cams = ring_cams(3)
    with pytest.raises(DisposeInputError, match="\\['a'\\] appear more than once"):
        Cameras.create(cams.K, cams.R, cams.t, None, image_size=cams.image_size, names=["a", "b", "a"])


def test_values_no_camera_has_are_refused():
    from dispose.errors import DisposeInputError
    K = np.array([[1000.0, 0, 500], [0, 1000, 400], [0, 0, 1]])
    ok = dict(K=np.stack([K, K]), R=np.stack([np.eye(3)] * 2), t=np.array([[0.0, 0, 4000], [800, 0, 4000]]),
              image_size=[[1000, 800]] * 2)
    Cameras.create(**ok)
    tiny = np.stack([K, np.diag([1e-200, 1e-200, 1.0]) + np.array([[0, 0, 500], [0, 0, 400], [0, 0, 0]])])
    with pytest.raises(DisposeInputError, match="at least 0.001 px") as e:  # det(K) underflowed: NaN rays
        Cameras.create(**{**ok, "K": tiny})
    assert e.value.field == "K[1]"
    with pytest.raises(DisposeInputError, match="boolean"):
        Cameras.create(**{**ok, "K": np.ones((2, 3, 3), dtype=bool)})
    with pytest.raises(DisposeInputError, match="coefficient beyond") as e:
        Cameras.create(**ok, dist=[[0.0, 0, 1e10, 0], [0, 0, 0, 0]])
    assert e.value.field == "dist[0]"
    cams = Cameras.create(**ok)
    with pytest.raises(DisposeInputError, match="share one float32 or float64 dtype") as e:
        Cameras(K=cams.K, R=cams.R.float(), t=cams.t, dist=cams.dist, image_size=cams.image_size)
    assert "R float32" in str(e.value)
