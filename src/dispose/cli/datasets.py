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
        frames = []
        for s in seqs:
            frames += load_panoptic(s, setup=setup, frames=frames_range)
        frames = simulate_detections(frames, seed=simulate_seed)
        info.update(data=str(root.resolve()), sequences=[s.name for s in seqs], setup=setup,
                    detections=f"SIMULATED with the scene generator's noise model, seed {simulate_seed}")
        print(f"NOTE: 2D detections are simulated (seed {simulate_seed}) on the real calibration "
              f"and ground truth of {', '.join(info['sequences'])}, setup {setup}")
        return frames, info
    from dispose.data.synthetic import SceneConfig, generate_frames
    seed = simulate_seed or 0
    scene = SceneConfig(num_people=(1, 4), num_views=5, seed=seed)
    frames = (generate_frames(scene, len(frames_range), first_frame=frames_range.start) if frames_range
              else generate_frames(scene, DEFAULT_SYNTHETIC_FRAMES))
    info.update(scene=config_to_dict(scene))
    return frames, info
