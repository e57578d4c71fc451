"""``dispose pseudo-label``: 2D pseudo-poses, correspondences and pseudo-3D with a training-free solver."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

from dispose import __version__
from dispose.cli.common import (check_output_dir, check_recording_files, code_digest, parse_image_size, parse_range,
                                reading_values)
from dispose.cli.datasets import load_dataset_frames
from dispose.configio import config_to_dict
from dispose.data.recording import (NO_LIMIT, READING_FLAGS, load_recording_frames, setting_text,
                                    source_fingerprint)
from dispose.data.user_detections import no_frames_in_range, range_coverage_note
from dispose.data.user_detections import calibration_hints, poorly_used_cameras, unused_cameras_text
from dispose.errors import DisposeInputError
from dispose.fileio import changed_files
from dispose.pipeline.methods import PipelineConfig, make_solver
from dispose.pipeline.run import frames_seen_twice, nobody_found_text, warn_few_people
from dispose.solvers.pseudo_label_format import INDEX_FILE, NOT_RECORDED, config_differences, read_index, short_repr
from dispose.solvers.pseudo_labels import PseudoLabelConfig, generate_pseudo_labels, labelling_config
from dispose.solvers.registry import solver_config

# The run settings stored in index.json["config"]["run"] (besides PseudoLabelConfig), each with the
# flag that sets it: a resume whose settings differ is refused, naming that flag.
RUN_FLAGS = {"solver": "--solver", "solver_config": "--solver", "dataset": "--dataset", "data": "--data",
             "simulate_detections": "--simulate-detections", "source": "--data"}
# A recording's run.data (and run.source) keys, each with the flag that sets it ("files" is the fingerprint
# of the calibration and the detections, named by what changed).
RECORDING_FLAGS = {"calibration": "--calibration", "detections": "--detections", "image_size": "--image-size",
                   **READING_FLAGS}
RESUME_FIX = "resume with the same settings, write to another --out, or pass --no-resume to label it again"
PANOPTIC_POSES = "hdPose3d_stage1_coco19"  # the ground-truth folder of a Panoptic sequence (dispose.data.panoptic)
RECORDING = "recording"  # the dataset kind of --calibration FILE --detections DIR (a user's recording)


def _guess_dataset(data: str) -> str:
    if data == "synthetic":
        return "synthetic"
    d = Path(data)
    if (d / "calibration_shelf.json").is_file():
        return "shelf"
    if (d / "calibration_campus.json").is_file():
        return "campus"
    if (d / PANOPTIC_POSES).is_dir() or any((p / PANOPTIC_POSES).is_dir() for p in d.iterdir()):
        return "panoptic"
    raise DisposeInputError("not a Shelf, Campus or Panoptic folder", file=d, field="--data",
                            fix="point --data at the dataset folder (or a Panoptic sequence), or pass --dataset")


def _check_recording_args(args) -> str:
    """``--calibration FILE --detections DIR``: a user's recording (dataset kind ``recording``)."""
    if args.data is not None:
        raise DisposeInputError("--data and --calibration/--detections name two sources", field="--data",
                                fix="pass a dataset with --data, or a recording with --calibration and --detections")
    check_recording_files(args.calibration, args.detections)
    if args.dataset is not None:
        raise DisposeInputError("--dataset names a dataset kind; --calibration/--detections are a recording",
                                field="--dataset", fix="drop --dataset (or use --data DIR for a dataset)")
    if args.simulate_detections is not None:
        raise DisposeInputError("--simulate-detections does not apply to a recording (it has its own detections)",
                                field="--simulate-detections", fix="drop --simulate-detections")
    _check_out(args.out, (args.calibration, args.detections))
    return RECORDING


def _check_out(out: str, inputs=()) -> None:
    """``--out``: a new folder, an empty one or a pseudo-label folder, outside the inputs."""
    check_output_dir(out, "--out", inputs)
    path = Path(out)
    if path.is_dir() and not (path / INDEX_FILE).is_file() and any(path.iterdir()):
        raise DisposeInputError("holds other files and no pseudo-labels", file=path, field="--out",
                                fix="write the pseudo-labels to a new or empty folder")


def _check_args(args) -> str:
    """The dataset kind, after refusing flags that cannot work together (before loading anything)."""
    if args.calibration or args.detections:
        return _check_recording_args(args)
    given = ["--image-size"] if args.image_size is not None else []
    given += [READING_FLAGS[key] for key, value in reading_values(args).items() if value]
    if given:
        raise DisposeInputError(f"{given[0]} applies to a recording (--calibration FILE --detections DIR)",
                                field=given[0], fix=f"drop {given[0]}")
    if args.data is None:
        raise DisposeInputError("nothing to label", field="--data",
                                fix="pass --data DIR|synthetic, or --calibration FILE --detections DIR")
    if args.data != "synthetic" and not Path(args.data).is_dir():
        raise DisposeInputError("data folder not found", file=args.data, field="--data",
                                fix="pass an existing Shelf, Campus or Panoptic folder, or 'synthetic'")
    dataset = args.dataset or _guess_dataset(args.data)
    if (dataset == "synthetic") != (args.data == "synthetic"):
        raise DisposeInputError(f"--dataset {dataset} with --data {args.data}", field="--dataset",
                                fix="synthetic frames need --data synthetic (and a folder needs another --dataset)")
    _check_out(args.out, () if args.data == "synthetic" else (args.data,))
    # empty ranges (parse_range), negative seeds and seeds for Shelf/Campus (load_dataset_frames) fail there
    return dataset


def _recording_files(args) -> dict:
    """The recording's paths (absolute), how it is read (``--cameras``, ``--setup``, ``--min-score``,
    ``--first-frame``; stored so that training with ``--pseudo-labels`` reads it the same way) and, when
    given, ``image_size`` [W, H] (``--image-size``)."""
    files = {"calibration": str(Path(args.calibration).resolve()), "detections": str(Path(args.detections).resolve())}
    # only the flags given (labels made before they were stored, or without them, resume and train alike)
    files.update({key: list(value) if key == "cameras" else value
                  for key, value in reading_values(args).items() if value})
    size = parse_image_size(args.image_size)
    return files if size is None else {**files, "image_size": list(size)}


def _load_frames(args, dataset: str, frames: range | None) -> tuple[list, dict]:
    if dataset == RECORDING:  # every frame in the range, indices as the detection files give them
        files = _recording_files(args)
        frames = load_recording_frames(files["calibration"], files["detections"], frames or range(NO_LIMIT),
                                       tuple(files.get("image_size", ())), **reading_values(args))
        return frames, {"dataset": RECORDING, **files}
    if dataset != "synthetic":
        # Shelf / Campus: the test split unless --frames; Panoptic: every frame with ground truth of the sequences
        # given (labels for training: not only the protocol's test sequences)
        split = "all" if (dataset in ("shelf", "campus") and frames) or dataset == "panoptic" else "test"
        return load_dataset_frames(dataset, args.data, frames, args.simulate_detections, split=split)
    return load_dataset_frames(dataset, None, frames, args.simulate_detections)  # frames a..b keep their indices


def _run_settings(args, dataset: str, pipeline: PipelineConfig, info: dict) -> dict:
    """Everything besides PseudoLabelConfig that changes the labels (JSON form, as stored)."""
    solver_cfg = solver_config(args.solver, mvpose=pipeline.mvpose)  # the config make_solver runs it with
    seed = args.simulate_detections if dataset != "synthetic" else args.simulate_detections or 0  # = the loader
    if dataset == RECORDING:
        data = _recording_files(args)
        data["files"] = source_fingerprint(data["calibration"], data["detections"], data.get("cameras", ()),
                                           data.get("setup", ""))  # a resume notices edits
    else:
        data = "synthetic" if dataset == "synthetic" else str(Path(args.data).resolve())
    run = {"dispose": __version__, "code": code_digest(), "solver": args.solver,
           "solver_config": config_to_dict(solver_cfg), "dataset": dataset, "data": data,
           "simulate_detections": seed, "source": info}
    return json.loads(json.dumps(run))


def _recording_key(key: str) -> str | None:
    """X of a config difference ``config.run.data.X...`` (or ``config.run.source.X...``), else None."""
    parts = key.split(".")
    return parts[3] if len(parts) > 3 and parts[1] == "run" and parts[2] in ("data", "source") else None


def _flag_text(key: str, value) -> str:
    """A recording setting (``run.data.<key>``, :data:`RECORDING_FLAGS`) as the flag that gives it
    (:func:`~dispose.data.recording.setting_text`); one not stored (the flag left out) as its default."""
    if value == NOT_RECORDED:
        value = None
    elif isinstance(value, (list, dict)) and key not in ("cameras", "image_size"):
        value = short_repr(value)
    return setting_text(RECORDING_FLAGS[key], key, value)


def _check_resume(out: Path, config: dict) -> None:
    """Refuse to add frames to a folder labelled with other settings (or with unrecorded ones)."""
    if not (out / INDEX_FILE).is_file():
        return
    index = read_index(out)
    diffs = config_differences(index.get("config", {}), config) if index["chunks"] else []
    if not diffs:
        return
    # a reading flag is named before the file list it changes
    key, was, now = next((d for d in diffs if _recording_key(d[0]) in READING_FLAGS), diffs[0])
    if "run" not in index.get("config", {}):
        raise DisposeInputError("these pseudo-labels do not record their solver, data and detection seed (written "
                                "by an older dispose), so resuming them could mix settings", file=out / INDEX_FILE,
                                field="--out", fix="write to another --out, or pass --no-resume to label it again")
    parts = key.split(".")  # config.run.<setting>... or config.pseudo_labels...
    if parts[1] == "run" and parts[2] in ("dispose", "code"):  # labels of another dispose version: not mixed
        raise DisposeInputError("the existing frames were labelled by another version of dispose (its code or "
                                "shipped checkpoints differ)", file=out / INDEX_FILE, field="--out",
                                fix="pass --no-resume to label every frame again, or write to another --out")
    flag = RUN_FLAGS.get(parts[2], "--out") if parts[1] == "run" else "--out"
    recording = isinstance(config["run"].get("data"), dict)  # this run reads a recording
    sub = _recording_key(key)
    if recording and sub in RECORDING_FLAGS:  # config.run.data.image_size ... of a recording
        flag = RECORDING_FLAGS[sub]
        raise DisposeInputError(f"the existing frames were labelled with other settings ({_flag_text(sub, was)}), "
                                f"this run has {_flag_text(sub, now)}", file=out / INDEX_FILE, field=flag,
                                fix=RESUME_FIX)
    if key == "config.run.data.files":
        changed = changed_files(was, now)
        calibration = any(c.startswith("calibration ") for c in changed)
        what = "calibration" if calibration else "detections"
        raise DisposeInputError(f"the recording's files changed since its frames were labelled ({', '.join(changed)}: "
                                "size or modification time), so new labels would not match the old ones",
                                file=config["run"]["data"][what], field=f"--{what}",
                                fix="pass --no-resume to label every frame again, or write to another --out")
    raise DisposeInputError(f"the existing frames were labelled with other settings: {key} was {short_repr(was)}, "
                            f"this run has {short_repr(now)}", file=out / INDEX_FILE, field=flag, fix=RESUME_FIX)


def run(args) -> int:
    frames_range = parse_range(args.frames)
    dataset = _check_args(args)
    frames, info = _load_frames(args, dataset, frames_range)
    if dataset == RECORDING and frames_range is not None:
        if not frames:
            held, _ = _load_frames(args, dataset, None)
            raise no_frames_in_range(args.frames, held, args.detections, held[0].meta["detections"] if held else "")
        note = range_coverage_note(frames, frames_range, args.frames, frames[0].meta["detections"], args.first_frame)
        if note:
            print(note)
    if not frames:
        where = f" in --frames {args.frames}" if args.frames else ""
        source, flag = (args.detections, "--detections") if dataset == RECORDING else (args.data, "--data")
        raise DisposeInputError(f"{dataset} has no frames{where}", file=source,
                                field="--frames" if args.frames else flag,
                                fix="pick frames the dataset has (START:STOP, STOP exclusive)")
    pipeline, cfg = PipelineConfig(), PseudoLabelConfig()
    settings = _run_settings(args, dataset, pipeline, info)
    if not args.no_resume:
        _check_resume(Path(args.out), labelling_config(cfg, settings))
    print(f"{dataset}: {len(frames)} frame{'' if len(frames) == 1 else 's'}; solver {args.solver}; writing {args.out}")
    solve = make_solver(args.solver, pipeline)
    summary = generate_pseudo_labels(frames, solve, args.out, cfg, resume=not args.no_resume, run=settings)
    if not summary.num_frames:
        k = summary.num_skipped
        print(f"nothing to label: the {k} frame{' is' if k == 1 else 's are'} in {args.out} already (--no-resume "
              f"labels {'it' if k == 1 else 'them'} again)")
        return 0
    n = summary.num_frames
    print(f"labelled {n} frame{'' if n == 1 else 's'} ({summary.num_skipped} already done) in {summary.seconds:.1f} s")
    seen = frames_seen_twice(frames)
    if not summary.num_people and seen:
        warnings.warn(nobody_found_text(seen, calibration_hints(frames)))
    elif not summary.num_skipped:  # every frame labelled now: the people accepted against those the detections suggest
        warn_few_people(frames, summary.num_people)
    bad = poorly_used_cameras(frames[0].cameras.names, *summary.camera_use)
    if bad:
        warnings.warn(unused_cameras_text(bad, done="labelled"))
    # a resume: the counts are those of the frames labelled now (the folder's others are not read again)
    where = f" (the {n} frame{'' if n == 1 else 's'} labelled now)" if summary.num_skipped else ""
    print(f"people{where}: {summary.num_people} accepted, {summary.rejected_skeletons} skeletons rejected")
    print(f"people per frame{where}:", dict(sorted(summary.people_per_frame.items())))
    print(f"views per person{where}:", dict(sorted(summary.views_per_person.items())))
    return 0
