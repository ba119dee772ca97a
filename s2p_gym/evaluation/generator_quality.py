"""``s2p-gym evaluate generator``: recurrent image quality on held-out episodes.

For each held-out episode (those in the checkpoint's ``split.json`` when it was trained on the
same dataset, otherwise every episode):

- **episode**: frames 1..T generated recurrently from the real I_0 and the states;
- **horizon h** (1, 5, 25 by default): from every ``stride``-th real frame I_t0, h recurrent
  steps; the h-th generated frame is compared with the real I_{t0+h}.

Two baselines are scored on the same target frames: ``copy_prev`` (the real previous frame
I_{t-1}, an oracle that knows the true past) and ``copy_first`` (the start frame I_0 or
I_t0). PSNR and SSIM need no weights. Full-frame figures are dominated by the static floor
and sky, so each is also reported over the **body region** (``body_psnr``, ``body_ssim``):
the pixels MuJoCo's segmentation rendering gives the task's moving geoms in the target frame
(:mod:`s2p_gym.envs.body_geometry`, from the stored physics state), dilated by
:data:`BODY_DILATION` pixels; a model that erases or misplaces the agent scores badly there
however well it draws the background. A generator with floor maps
(:mod:`s2p_gym.models.floor`) is fed the exact camera of each stored physics state; the
whole episodes are also generated with the camera tracked as the synthetic env tracks it
(integrated from the states from the episode's first root x), scored as ``tracked_*``, so
the drift of the integration is measured on the same frames. LPIPS
(:mod:`s2p_gym.evaluation.lpips`) is computed when its weights are on disk, and the JSON says
which files made it or why it is missing; FID is not computed (it needs Inception weights, and
a few held-out episodes are too few frames for a stable estimate).
"""

from __future__ import annotations

import json
import logging
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, NamedTuple, get_args

import numpy as np
from tqdm import tqdm

from s2p_gym.config import ComputeConfig, Inline
from s2p_gym.data.loader import OfflineData, load_offline_data, other_build_warning
from s2p_gym.devices import autocast, resolve_compute
from s2p_gym.envs.body_geometry import body_masks, env_for_dataset
from s2p_gym.envs.camera_geometry import camera_positions
from s2p_gym.evaluation.lpips import LPIPS, LPIPS_BACKBONES
from s2p_gym.evaluation.metrics import dilate, psnr, ssim
from s2p_gym.io import save_gif, save_strip, write_json
from s2p_gym.models.backbones import existing_file
from s2p_gym.models.generator import S2PGenerator
from s2p_gym.plot import Series, line_plot

logger = logging.getLogger(__name__)

FID_NOT_COMPUTED = (
    "FID is not computed: it needs Inception weights, which are never downloaded, and a few "
    "held-out episodes are too few frames for a stable estimate."
)

BODY_DILATION = 2
"""Pixels the body masks are grown by: the region also scores the body's outline, where a
blurred or shifted limb shows first."""

BY_STEP_SMOOTHING = 11
"""Steps of the running mean in the PSNR-by-step plot, odd to centre it (per-frame PSNR of a
few episodes is too noisy to read; the JSON keeps the raw means)."""


LpipsNet = Literal["alex", "vgg", "none"]
"""An LPIPS backbone of :data:`~s2p_gym.evaluation.lpips.LPIPS_BACKBONES`, or ``none``."""
LPIPS_NETS: tuple[str, ...] = get_args(LpipsNet)


@dataclass
class EvaluateGeneratorConfig:
    """Arguments of ``s2p-gym evaluate generator``."""

    checkpoint: str = "runs/generator/reacher-easy-random"
    """Folder of a trained generator (``S2PGenerator.load``): a training run's folder."""
    dataset: str = "s2p/reacher-easy-random"
    """Dataset whose held-out episodes are generated."""
    horizons: tuple[int, ...] = (1, 5, 25)
    """Fixed horizons (recurrent steps from a real frame), e.g. ``--horizons 1 5 25``."""
    stride: int = 10
    """Start a fixed-horizon rollout at every stride-th frame."""
    max_episodes: int = 10
    """Held-out episodes to use at most."""
    zero_image: bool = False
    """Feed a black previous image at every step (the paper's ablation)."""
    json: str | None = None
    """Write the figures here (unset: ``<checkpoint>/evaluation.json``)."""
    gif: str | None = None
    """Write the real | generated | error GIF here (unset: beside the JSON)."""
    gif_frames: int | None = None
    """Frames of the first episode in the GIF (unset: the whole episode); the strip spans them."""
    compute: Inline[ComputeConfig] = field(default_factory=ComputeConfig)
    """Device, CPU threads and precision of the generator (the scores are computed on the CPU
    from the uint8 frames either way). Batch-1 recurrent generation is too small a workload
    to split: on a busy machine one thread runs it fastest."""
    lpips_net: LpipsNet = "alex"
    """LPIPS backbone: ``alex`` (LPIPS's default), ``vgg``, or ``none`` to skip LPIPS. It is
    computed only from local weights; without them the JSON says what was missing."""
    lpips_backbone: str | None = None
    """The backbone's ImageNet weights as torchvision saves them (unset: torchvision's cache
    file, e.g. ``$TORCH_HOME/hub/checkpoints/alexnet-owt-7be5be79.pth``)."""
    lpips_lin: str | None = None
    """LPIPS v0.1 linear weights (unset: ``weights/v0.1/<net>.pth`` of an installed ``lpips``
    package)."""
    body_region: bool = True
    """Also score the body region (``body_psnr``, ``body_ssim``), located from the dataset's
    physics states; ``--no-body-region`` for datasets without them (augmented ones)."""

    def __post_init__(self) -> None:
        if self.lpips_net not in LPIPS_NETS:
            raise ValueError(
                f"lpips_net must be 'none' or one of {sorted(LPIPS_BACKBONES)}, got "
                f"{self.lpips_net!r}."
            )
        for name, minimum in (("stride", 1), ("max_episodes", 1)):
            if getattr(self, name) < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {getattr(self, name)}.")
        if self.gif_frames is not None and self.gif_frames < 1:
            raise ValueError(f"gif_frames must be >= 1 (or unset), got {self.gif_frames}.")
        # Fail here, before a checkpoint or dataset is loaded.
        horizons = tuple(self.horizons)
        ints = all(isinstance(h, (int, np.integer)) and not isinstance(h, bool) for h in horizons)
        if not (horizons and ints and min(horizons) >= 1):
            raise ValueError(
                f"horizons must be positive ints such as (1, 5, 25), got {self.horizons!r}."
            )
        self.horizons = tuple(int(h) for h in horizons)
        if self.lpips_backbone is not None:
            existing_file(self.lpips_backbone, "LPIPS backbone weights")
        if self.lpips_lin is not None:
            existing_file(self.lpips_lin, "LPIPS linear weights")


class LocalLPIPS(NamedTuple):
    """The LPIPS model an evaluation scores with, or why there is none."""

    model: LPIPS | None
    why_not: str | None


def local_lpips(config: EvaluateGeneratorConfig, image_size: int) -> LocalLPIPS:
    """The LPIPS model of ``config`` from local weights, for frames of ``image_size`` px.

    Files the user named must exist (``FileNotFoundError``) and fit the frames
    (``ValueError``); when only the default places were searched, a missing file or too small
    frames skip LPIPS with a warning.
    """
    if config.lpips_net == "none":
        return LocalLPIPS(None, "LPIPS was skipped (lpips_net 'none').")
    named = config.lpips_backbone is not None or config.lpips_lin is not None
    minimum = LPIPS_BACKBONES[config.lpips_net].min_image_size
    try:
        if image_size < minimum:
            raise ValueError(
                f"LPIPS with {config.lpips_net} needs frames of at least {minimum} px, these "
                f"are {image_size} px (lpips_net 'vgg' takes 16 px and up)."
            )
        model = LPIPS.from_local(config.lpips_net, config.lpips_backbone, config.lpips_lin)
    except (FileNotFoundError, ValueError) as error:
        if named:
            raise
        logger.warning("LPIPS is not computed: %s", error)
        return LocalLPIPS(None, f"LPIPS is not computed: {error}")
    return LocalLPIPS(model, None)


def fixed_horizon_rollouts(
    generator,
    frames: np.ndarray,
    states: np.ndarray,
    horizon: int,
    stride: int,
    cameras: np.ndarray | None = None,
    **generate,
) -> tuple[np.ndarray, np.ndarray]:
    """Rollouts of ``horizon`` recurrent steps from every ``stride``-th real frame of one
    episode (``frames``/``states`` of shape ``(T, ...)``; with floor maps, the cameras
    ``(T, 2)`` of its frames).

    Returns the start indices ``t0`` and the generated frames for ``t0 + horizon``: the last
    frame of each rollout, to compare with ``frames[t0 + horizon]``. ``generate`` goes to
    :meth:`S2PGenerator.generate` (``zero_image``...).
    """
    t0 = np.arange(0, len(frames) - horizon, stride)
    if len(t0) == 0:
        return t0, np.empty((0, *frames.shape[1:]), dtype=np.uint8)
    rollout_states = np.stack([states[t + 1 : t + horizon + 1] for t in t0])
    if cameras is not None:
        generate["cameras"] = np.stack([cameras[t + 1 : t + horizon + 1] for t in t0])
    return t0, generator.generate(rollout_states, frames[t0], **generate)[:, -1]


def read_split(checkpoint: Path) -> dict | None:
    """The ``split.json`` a training run wrote into ``checkpoint`` (None: it has none)."""
    split_path = checkpoint / "split.json"
    return json.loads(split_path.read_text()) if split_path.is_file() else None


def trained_on_builds(split: dict) -> list[list[str]]:
    """Every build (requirement list) of the dataset a run's weights trained on, from its
    ``split`` (none for a run without one)."""
    return split.get("trained_on_requirements", [])


def evaluation_episodes(
    data: OfflineData, checkpoint: Path, dataset: str, limit: int
) -> tuple[np.ndarray, bool]:
    """Episode start frames to evaluate, and whether they were held out from training."""
    split = read_split(checkpoint)
    if split is not None and split["dataset"] == dataset:
        return np.asarray(split["holdout_episode_starts"][:limit]), True
    return np.unique(data.episode_start)[:limit], False


def mean_by_step(episodes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-step mean of per-frame scores over episodes, each step over the episodes that are
    that long (episodes may differ in length), and how many episodes each step averages."""
    if not episodes:
        raise ValueError("mean_by_step needs the scores of at least one episode.")
    length = max(len(e) for e in episodes)
    total, count = np.zeros(length), np.zeros(length, np.int64)
    for scores in episodes:
        total[: len(scores)] += scores
        count[: len(scores)] += 1
    return total / count, count


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Running mean over ``window`` values centred on each (an odd ``window`` is exactly
    centred), shorter at the ends instead of padded."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}.")
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(len(values))
    low = np.maximum(index - window // 2, 0)
    high = np.minimum(index + window - window // 2, len(values))
    return (cumulative[high] - cumulative[low]) / (high - low)


def plot_psnr_by_step(
    path: Path, by_step: dict[str, list[float]], episodes: int, metric: str = "psnr"
) -> None:
    """``metric`` (``psnr``, ``ssim``) of the whole-episode recurrent generation at each step,
    beside the copy baselines: where the rollout's drift overtakes the baselines."""
    labels = {
        metric: "generator (recurrent from I_0)",
        f"tracked_{metric}": "generator, camera tracked from the states",
        f"copy_prev_{metric}": "copy the previous real frame",
        f"copy_first_{metric}": "copy I_0",
    }
    series = []
    for name, label in labels.items():
        if name not in by_step:  # tracked_*: floor maps only
            continue
        smoothed = running_mean(np.asarray(by_step[name]), BY_STEP_SMOOTHING)
        series.append(Series(label, list(range(1, len(smoothed) + 1)), smoothed.tolist()))
    line_plot(
        path,
        series,
        title=f"{metric.upper()} per step, mean of {episodes} episode"
        f"{'s' if episodes != 1 else ''} ({BY_STEP_SMOOTHING}-step running mean)",
        xlabel="step of the episode",
        ylabel="PSNR (dB)" if metric == "psnr" else metric.upper(),
    )


class Scores:
    """Per-frame scores of generated frames and of the baselines, by group (``episode``,
    ``horizon_<h>``) and name (``psnr``, ``copy_prev_ssim``...), for their means."""

    def __init__(self, lpips_model: LPIPS | None) -> None:
        self.metrics = {"psnr": psnr, "ssim": ssim}
        if lpips_model is not None:
            self.metrics["lpips"] = lpips_model.distance
        self.groups: dict[str, dict[str, list[np.ndarray]]] = {}

    def record(
        self,
        group: str,
        prefix: str,
        predicted: np.ndarray,
        target: np.ndarray,
        region: np.ndarray | None = None,
    ) -> None:
        """Scores ``predicted`` against ``target`` frames by every metric, under ``prefix``
        (``""``: the generator; ``copy_prev_``, ``copy_first_``: the baselines), and PSNR and
        SSIM over the body ``region`` (``(N, H, W)`` bool) when there is one."""
        scored = dict(self.groups.setdefault(group, {}))
        for metric, score in self.metrics.items():
            scored.setdefault(f"{prefix}{metric}", []).append(score(predicted, target))
        if region is not None:
            for metric, score in (("psnr", psnr), ("ssim", ssim)):
                name = f"{prefix}body_{metric}"
                scored.setdefault(name, []).append(score(predicted, target, region))
        self.groups[group] = scored

    def record_baselines(
        self,
        group: str,
        generated,
        target,
        previous: np.ndarray,
        start: np.ndarray,
        region: np.ndarray | None = None,
    ) -> None:
        """The generator's frames and the two baselines (the real previous frame, the real
        start frame) against the same ``target`` frames."""
        self.record(group, "", generated, target, region)
        self.record(group, "copy_prev_", previous, target, region)
        self.record(group, "copy_first_", start, target, region)

    def means(self) -> dict[str, dict]:
        """Mean of every score over all the frames of its group (body scores: over the frames
        whose region is not empty), and the group's frame count."""
        report = {}
        for group, values in self.groups.items():
            report[group] = {
                name: float(np.nanmean(np.concatenate(parts))) for name, parts in values.items()
            }
            report[group]["frames"] = int(sum(len(p) for p in values["psnr"]))
        return report

    def episode_by_step(self) -> dict[str, list]:
        """The whole-episode scores per step of the episode, averaged over the episodes that
        long, and how many episodes each step averages (``episodes``)."""
        by_step = {
            name: mean_by_step(parts)
            for name, parts in self.groups["episode"].items()
            if "body_" not in name  # the per-step curves are full-frame
        }
        report = {name: np.round(means, 3).tolist() for name, (means, _) in by_step.items()}
        report["episodes"] = by_step["psnr"][1].tolist()
        return report


def score_episode(
    generator,
    frames: np.ndarray,
    states: np.ndarray,
    config: EvaluateGeneratorConfig,
    scores,
    regions: np.ndarray | None = None,
    cameras: np.ndarray | None = None,
    tracked_cameras: np.ndarray | None = None,
) -> np.ndarray:
    """Records the scores of one episode (whole-episode generation from the real I_0 and each
    fixed horizon), over the body ``regions`` of its frames too when given; returns its
    real | generated | error frames for the GIF. With floor maps, ``cameras`` are the frames'
    exact cameras and ``tracked_cameras`` those the synthetic env would track (scored on
    the whole episode as ``tracked_*``)."""
    episode_cameras = None if cameras is None else cameras[1:]
    generated = generator.generate(
        states[1:], frames[0], zero_image=config.zero_image, cameras=episode_cameras
    )
    first = np.broadcast_to(frames[0], frames[1:].shape)
    region = None if regions is None else regions[1:]
    scores.record_baselines("episode", generated, frames[1:], frames[:-1], first, region)
    if tracked_cameras is not None:
        tracked = generator.generate(
            states[1:], frames[0], zero_image=config.zero_image, cameras=tracked_cameras[1:]
        )
        scores.record("episode", "tracked_", tracked, frames[1:], region)
    for h in config.horizons:
        t0, last = fixed_horizon_rollouts(
            generator, frames, states, h, config.stride, cameras, zero_image=config.zero_image
        )
        if len(t0):
            target = frames[t0 + h]
            region = None if regions is None else regions[t0 + h]
            scores.record_baselines(
                f"horizon_{h}", last, target, frames[t0 + h - 1], frames[t0], region
            )
    shown = slice(None, config.gif_frames)
    error = np.abs(generated.astype(np.int16) - frames[1:].astype(np.int16)).astype(np.uint8)
    return np.concatenate([frames[1:][shown], generated[shown], error[shown]], axis=2)


def evaluate_generator(config: EvaluateGeneratorConfig) -> dict:
    """Runs the evaluation of ``config`` and writes the JSON, GIF and strip."""
    compute = resolve_compute(config.compute)
    checkpoint = Path(config.checkpoint)
    generator = S2PGenerator.load(checkpoint, device=compute.device)
    lpips_model, lpips_missing = local_lpips(config, generator.config.image_size)
    floor = generator.floor
    with_physics = config.body_region or floor is not None
    data = load_offline_data(config.dataset, with_physics=with_physics)
    if data.frames is None:
        raise ValueError(f"{config.dataset} stores states only; nothing to compare against.")
    data = data.resized(generator.config.image_size)
    body_env = None
    if config.body_region or floor is not None:
        body_env = env_for_dataset(config.dataset, generator.config.image_size)
    split = read_split(checkpoint) or {}
    trained_on = trained_on_builds(split) if split else None
    if split.get("dataset") == config.dataset:
        warning = other_build_warning(
            str(checkpoint), config.dataset, trained_on, data.requirements
        )
        if warning:
            warnings.warn(warning, stacklevel=2)
    starts, held_out = evaluation_episodes(data, checkpoint, config.dataset, config.max_episodes)

    scores, gif_frames, body_fraction = Scores(lpips_model), None, []
    for start in tqdm(starts, desc="evaluating", unit="episode"):
        length = int(np.sum(data.episode_start == start))
        episode = slice(start, start + length)
        regions = cameras = tracked = None
        if config.body_region:
            masks = body_masks(body_env, data.physics[episode], data.scene[episode])
            regions = dilate(masks, BODY_DILATION)
            body_fraction.append(regions.mean())
        if floor is not None:
            cameras = camera_positions(body_env, data.physics[episode], data.scene[episode])
            cameras = cameras.camera
            root_x0 = floor.root_x(data.physics[start : start + 1])[0]
            tracked = floor.track(data.states[episode], root_x0)
        with autocast(compute.device, compute.precision):
            strip = score_episode(
                generator,
                data.frames[episode],
                data.states[episode],
                config,
                scores,
                regions,
                cameras,
                tracked,
            )
        gif_frames = strip if gif_frames is None else gif_frames
    if body_env is not None:
        body_env.close()

    report: dict = {
        "checkpoint": str(checkpoint),
        "dataset": config.dataset,
        "episodes": len(starts),
        "held_out": held_out,
        "zero_image": config.zero_image,
        "compute": compute.describe(),
        "image_size": generator.config.image_size,
        "modulation": generator.config.modulation,
        "positional_encoding": generator.config.positional_encoding,
        # The whole architecture, so a results file says which options made its figures.
        "generator_config": generator.config.to_dict(),
        # Which simulator made the scored episodes, and every build of the training dataset
        # the weights saw; they differ when the dataset was rebuilt under another.
        "dataset_requirements": list(data.requirements),
        "training_dataset": split.get("dataset"),
        "training_dataset_requirements": trained_on,
        # Which weights made the LPIPS figures (None: not computed, see not_computed).
        "lpips": asdict(lpips_model.weights) if lpips_model else None,
        "fid": None,
        "not_computed": [reason for reason in (lpips_missing, FID_NOT_COMPUTED) if reason],
        # What the body_* figures score: None when --no-body-region.
        "body_region": {
            "definition": "segmentation of the moving geoms in the target frame, dilated",
            "dilation_px": BODY_DILATION,
            "mean_fraction_of_frame": float(np.mean(body_fraction)),
        }
        if body_fraction
        else None,
        **scores.means(),
    }
    if "episode" in scores.groups:
        report["episode_by_step"] = scores.episode_by_step()
    _write_outputs(config, checkpoint, report, gif_frames)
    return report


def _write_outputs(config, checkpoint: Path, report: dict, gif_frames) -> None:
    """The JSON, the PSNR-by-step plot beside it, the GIF and its strip."""
    json_path = Path(config.json) if config.json is not None else checkpoint / "evaluation.json"
    write_json(json_path, report)
    if "episode_by_step" in report:
        plot_path = json_path.with_name(f"{json_path.stem}_by_step.png")
        plot_psnr_by_step(plot_path, report["episode_by_step"], report["episodes"])
        ssim_path = json_path.with_name(f"{json_path.stem}_ssim_by_step.png")
        plot_psnr_by_step(ssim_path, report["episode_by_step"], report["episodes"], "ssim")
    gif_path = Path(config.gif) if config.gif is not None else json_path.with_suffix(".gif")
    if gif_frames is not None:
        save_gif(gif_path, gif_frames, fps=10, scale=2)
        save_strip(gif_path.with_suffix(".png"), gif_frames, max_frames=6)
