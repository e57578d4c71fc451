"""Data-parallel inference: worker processes and batched chunks give the single-process predictions."""
from __future__ import annotations

import os
import warnings
from dataclasses import replace

import numpy as np
import pytest

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.methods import make_method
from dispose.pipeline.parallel import MethodSpec, ParallelRunner, predict_frames
from dispose.pipeline.run import run_method, run_spec


def frames(n=7):
    return generate_frames(SceneConfig(num_people=(1, 3), num_views=4, seed=11), n)


def same(a, b, atol=1e-6):
    assert len(a) == len(b)
    for p, q in zip(a, b):
        assert p.frame == q.frame and p.poses.shape == q.poses.shape
        np.testing.assert_allclose(np.nan_to_num(p.poses), np.nan_to_num(q.poses), atol=atol)
        np.testing.assert_array_equal(p.edges, q.edges)


def test_batched_run_equals_frame_by_frame():
    fs = frames()
    method = make_method("dispose")
    one, _ = run_method(method, fs, progress=False, batch_frames=1)
    chunked, timing = run_method(method, fs, progress=False, batch_frames=3)
    same(one, chunked, atol=1e-3)
    assert timing.frames == len(fs)
    same(predict_frames(method, fs, 4), chunked, atol=1e-3)


def _with_duplicate(frame):
    """``frame`` whose first view holds its first detection twice (a detector without NMS)."""
    view = frame.views[0]
    poses = np.concatenate([view.poses, view.poses[:1] + [1.0, 1.0, 0.0]])
    ids = None if view.person_ids is None else np.concatenate([view.person_ids, view.person_ids[:1]])
    return replace(frame, views=(replace(view, poses=poses, person_ids=ids),) + tuple(frame.views[1:]))


def test_two_workers_equal_one_process_in_frame_order():
    fs = frames()
    fs[3] = _with_duplicate(fs[3])
    chunks_one, chunks_two = [], []
    with pytest.warns(UserWarning, match="duplicate detections"):
        ref, _ = run_spec(MethodSpec("dispose"), fs, workers=1, progress=False, batch_frames=2,
                          on_chunk=chunks_one.append)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with ParallelRunner(MethodSpec("dispose"), 2, batch_frames=2, warmup=fs[0]) as runner:
            assert runner.startup_seconds > 0
            got = runner.predict(fs, on_chunk=chunks_two.append)
            got_again = runner.predict(fs[3:4])
            assert runner.predict([]) == []
    # a worker's warning reaches this process, once per runner, attributed to the dispose code that raised it
    dup = [w for w in caught if "duplicate detections" in str(w.message)]
    assert len(dup) == 1 and "dispose" in dup[0].filename
    same(ref, got, atol=1e-3)
    same(ref[3:4], got_again, atol=1e-3)
    # every chunk reaches on_chunk as it is done, in frame order (what resumable predict runs save)
    for chunks in (chunks_one, chunks_two):
        assert len(chunks) > 1 and [p.frame for c in chunks for p in c] == [f.index for f in fs]


def test_bad_checkpoint_is_a_clear_error_before_any_worker_starts(tmp_path):
    with pytest.raises(DisposeInputError, match="checkpoint"):
        ParallelRunner(MethodSpec("dispose", checkpoint=str(tmp_path / "missing")), 2)


def test_bad_worker_count_is_refused():
    with pytest.raises(DisposeInputError, match="workers"):
        ParallelRunner(MethodSpec("compose"), 0)
    with pytest.raises(DisposeInputError, match="batch_frames"):
        run_spec(MethodSpec("compose"), frames(1), workers=1, batch_frames=0)


def test_workers_exit_when_their_parent_is_killed(tmp_path):
    """A pool worker's watchdog (kill -9 of the command would leave the workers running otherwise)."""
    import os
    import subprocess
    import sys
    import time
    child = "from dispose.pipeline.parallel import _exit_when_orphaned; _exit_when_orphaned({})"
    parent = (f"import os, subprocess, sys; p = subprocess.Popen([sys.executable, '-c', {child!r}.format(os.getpid())], "
              "stdout=subprocess.DEVNULL); print(p.pid, flush=True)")  # exits at once, orphaning the child
    pid = int(subprocess.run([sys.executable, "-c", parent], capture_output=True, text=True, check=True).stdout)
    deadline = time.monotonic() + 60  # the child imports torch first
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    os.kill(pid, 9)
    raise AssertionError("the orphaned worker did not exit")


def test_shipped_names_the_shipped_checkpoint():
    from dispose.pipeline.methods import SHIPPED
    assert make_method("dispose-stage1", checkpoint=SHIPPED) is not None
    with pytest.raises(DisposeInputError, match="training-free"):
        make_method("mvpose", checkpoint="runs/x")


def test_a_camera_whose_detections_never_join_a_person_is_named():
    from dispose.pipeline.run import unused_cameras
    fs = generate_frames(SceneConfig(num_people=(2, 3), num_views=4, seed=11), 6)
    method = make_method("compose")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a rig whose cameras fit: no warning
        preds, _ = run_method(method, fs, progress=False)
    assert unused_cameras(fs, preds) == []
    # camera 2's detections shifted by 150 px (e.g. its K belongs to another image size): found without it
    shifted = [replace(f, views=tuple(replace(v, poses=v.poses + [150.0, 0.0, 0.0]) if i == 2 else v
                                      for i, v in enumerate(f.views))) for f in fs]
    with pytest.warns(UserWarning, match=rf"few detections of camera\(s\) {fs[0].cameras.names[2]} \([0-2] of its "):
        preds, _ = run_method(method, shifted, progress=False)
    assert [bad[0] for bad in unused_cameras(shifted, preds)] == [fs[0].cameras.names[2]]


def test_people_seen_from_the_waist_up_are_kept():
    """Knees and ankles unseen in every view (people at a desk): 11 joints, fewer than the release's training
    filter of 12 visible joints, which prediction does not apply (PREDICTION_MIN_VISIBLE_JOINTS)."""
    fs = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=11), 3)
    legs = [7, 8, 13, 14]  # Panoptic-15 knees and ankles
    waist_up = []
    for f in fs:
        views = []
        for v in f.views:
            poses = v.poses.copy()
            poses[:, legs] = 0.0
            views.append(replace(v, poses=poses))
        waist_up.append(replace(f, views=tuple(views)))
    for name in ("compose", "dispose"):
        preds, _ = run_method(make_method(name), waist_up, progress=False)
        assert [p.poses.shape[0] for p in preds] == [2, 2, 2], name


def test_a_worker_warning_raised_for_the_caller_names_dispose_code_not_the_pool():
    """user_stacklevel finds no user frame in a worker process: the warning names the outermost dispose frame
    (so the command line shows it as a dispose warning), not concurrent.futures."""
    from dispose.data.frames import Frame
    frame = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=1), 1)[0]
    one = [Frame(index=i, cameras=frame.cameras.subset([0]), views=frame.views[:1]) for i in range(2)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with ParallelRunner(MethodSpec("triangulate"), 2, batch_frames=1) as runner:
            runner.predict(one)
    raised = [w for w in caught if "no method can triangulate" in str(w.message)]
    assert raised and all("/dispose/" in w.filename and "concurrent" not in w.filename for w in raised)


def test_an_interrupt_stops_the_workers_at_once_and_they_ignore_ctrl_c():
    """SIGTERM used to wait for the workers' running chunks (whose frames were then dropped); a Ctrl-C sent to
    the process group printed a traceback from every worker. Workers now ignore SIGINT and the parent stops them."""
    import signal
    import time
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=0), 2)
    with pytest.raises(KeyboardInterrupt):
        with ParallelRunner(MethodSpec("triangulate"), 2, warmup=frames[0]) as runner:
            workers = list(runner._processes)
            assert len(workers) == 2 and all(w.is_alive() for w in workers)
            for w in workers:
                os.kill(w.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends them too
            time.sleep(0.5)
            assert all(w.is_alive() for w in workers)  # ignored
            t0 = time.monotonic()
            raise KeyboardInterrupt
    while any(w.is_alive() for w in workers) and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    assert not any(w.is_alive() for w in workers) and time.monotonic() - t0 < 10
