"""Loading the frames of a named dataset for ``eval`` and ``pseudo-label``."""
from __future__ import annotations

from pathlib import Path

from dispose.configio import config_to_dict
from dispose.data.frames import Frame
from dispose.data.paths import default_data_root
from dispose.errors import DisposeInputError


DEFAULT_SETUP = "CMU0"  # = the --setup default of `dispose eval` (the paper's training rig)
DEFAULT_SYNTHETIC_FRAMES = 100  # ours: frames of `dispose eval synthetic` without --frames


def _data_dir(dataset: str, data: str | None) -> Path:
    d = Path(data) if data else default_data_root() / dataset
    if not d.is_dir():
        raise DisposeInputError("dataset folder not found", file=d, field="--data",
                                fix=f"pass --data pointing at the {dataset} folder")
    return d


def _panoptic_split(seqs: list[Path], split: str, frames_range: range | None) -> tuple[list[Path], int, str]:
    """The sequences and the ground-truth stride to read for ``split``, and what they are in words.

    ``split="test"``: the protocol's test sequences among ``seqs`` (:data:`~dispose.data.panoptic.TEST_SEQUENCES`),
    every :data:`~dispose.data.panoptic.TEST_STRIDE`-th ground-truth file; when none of them is there, every
    frame of the sequences given, said to be no test split. ``--frames`` (``frames_range``) reads those frames.
    """
    from dispose.data.panoptic import TEST_SEQUENCES, TEST_STRIDE
    if frames_range is not None:
        return seqs, 1, f"frames {frames_range.start}:{frames_range.stop} (--frames)"
    if split != "test":
        return seqs, 1, "every frame with ground truth"
    test = [s for s in seqs if s.name in TEST_SEQUENCES]
    if test:
        return test, TEST_STRIDE, (f"the test split (of the test sequences {', '.join(TEST_SEQUENCES)}, those "
                                   f"here, every {TEST_STRIDE}th ground-truth file)")
    return seqs, 1, (f"every frame with ground truth; NOT the test split: none of the test sequences "
                     f"({', '.join(TEST_SEQUENCES)}) is in the folder, so the numbers do not compare with the "
                     "papers' Panoptic tables")


def load_dataset_frames(dataset: str, data: str | None, frames_range: range | None, simulate_seed: int | None,
                        setup: str | None = None, split: str = "test") -> tuple[list[Frame], dict]:
    """Frames of ``dataset`` (shelf, campus, panoptic, synthetic) and a description of where they came from.
    ``setup``: the Panoptic camera setup (None = :data:`DEFAULT_SETUP`); given for another dataset, an error."""
    info: dict = {"dataset": dataset}
    if setup is not None and dataset != "panoptic":
        raise DisposeInputError(f"--setup chooses Panoptic cameras; {dataset} has its own", field="--setup",
                                fix="drop --setup")
    setup = DEFAULT_SETUP if setup is None else setup
    if simulate_seed is not None and simulate_seed < 0:
        raise DisposeInputError(f"the seed must be >= 0, got {simulate_seed}", field="--simulate-detections",
                                fix="pass a non-negative integer seed")
    if dataset in ("shelf", "campus"):
        if simulate_seed is not None:
            raise DisposeInputError(f"--simulate-detections does not apply to {dataset} (it has real detections)",
                                    field="--simulate-detections", fix="drop --simulate-detections")
        from dispose.data.shelf import load_shelf_campus
        frames = load_shelf_campus(_data_dir(dataset, data), dataset, split=split, frames=frames_range)
        info["data"] = str(_data_dir(dataset, data).resolve())
        info["detections"] = frames[0].meta.get("detections") if frames else None
        if info["detections"] == "none":
            raise DisposeInputError("no 2D detections found", file=_data_dir(dataset, data), field="--data",
                                    fix="put the BODY25 files in DIR/openpose_body25 or a pred_*.pkl in DIR")
        return frames, info
    if dataset == "panoptic":
        from dispose.data.panoptic import load_panoptic
        from dispose.data.synthetic import simulate_detections
        if simulate_seed is None:
            raise DisposeInputError("Panoptic has no real 2D detections here", field="--simulate-detections",
                                    fix="pass --simulate-detections SEED to draw them with the noise model")
        root = _data_dir(dataset, data)
        seqs = [root] if (root / "hdPose3d_stage1_coco19").is_dir() else sorted(
            p for p in root.iterdir() if (p / "hdPose3d_stage1_coco19").is_dir())
        if len(seqs) > 1 and frames_range is not None:
            raise DisposeInputError(f"{root} holds {len(seqs)} sequences with their own frame numbers; --frames "
                                    "applies to one sequence", file=root, field="--frames",
                                    fix=f"pass --data {root / seqs[0].name} (one sequence) with --frames, or drop "
                                        "--frames to evaluate every frame of every sequence")
        seqs, stride, info["split"] = _panoptic_split(seqs, split, frames_range)
        frames = []
        for s in seqs:
            frames += load_panoptic(s, setup=setup, frames=frames_range, stride=stride)
        frames = simulate_detections(frames, seed=simulate_seed)
        info.update(data=str(root.resolve()), sequences=[s.name for s in seqs], setup=setup,
                    detections=f"SIMULATED with the scene generator's noise model, seed {simulate_seed}")
        print(f"NOTE: 2D detections are simulated (seed {simulate_seed}) on the real calibration "
              f"and ground truth of {', '.join(info['sequences'])}, setup {setup}; frames: {info['split']}")
        return frames, info
    from dispose.data.synthetic import SceneConfig, generate_frames
    seed = simulate_seed or 0
    scene = SceneConfig(num_people=(1, 4), num_views=5, seed=seed)
    frames = (generate_frames(scene, len(frames_range), first_frame=frames_range.start) if frames_range
              else generate_frames(scene, DEFAULT_SYNTHETIC_FRAMES))
    info.update(scene=config_to_dict(scene))
    return frames, info
