"""The run folder every trainer shares: refuse or resume, checkpoints, logs, progress, summary.

A trainer (generator, dynamics, SAC, offline learners) builds its models, then::

    run = Run(config.run, "generator", checkpoint_marker="trainer.json")
    if run.checkpoint is not None:                # only when resuming
        state = load_from(run.checkpoint)
    for step in run.steps(total, initial=step):   # a progress bar
        ...
        if step % every == 0:
            run.save_checkpoint(step, write_into)  # write_into(folder) writes the files
            run.log("log", {"step": step, "loss": loss})
    run.finish({"loss": loss})                    # summary.json, written last

Checkpoints live in ``<out>/checkpoints/step_<N>/``. Each is written into a hidden staging
folder and made visible by one ``rename``, so a crash at any point leaves the previous
checkpoint complete and never a half-written one; older checkpoints are deleted only after the
new one is in place. ``summary.json`` is written last: its presence means the run finished.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from s2p_gym.checkpoint import (
    load_tensors,
    module_state_from_tensors,
    module_to_tensors,
    optimizer_from_tensors,
    optimizer_to_tensors,
    random_state,
    restore_random_state,
    save_tensors,
)
from s2p_gym.config import ComputeConfig
from s2p_gym.devices import resolve_compute, resolve_device
from s2p_gym.io import append_csv_row, process_alive, write_json, writer_pid
from s2p_gym.training import distributed
from s2p_gym.training.distributed import agree, world_size

__all__ = [
    "OLD_LAYOUT_MARKERS",
    "Run",
    "RunConfig",
    "latest_checkpoint",
    "refuse_old_layout",
]

CHECKPOINTS = "checkpoints"
"""Folder of a run's checkpoints, one ``step_<N>`` folder each."""
STAGING_PREFIX = ".staging-"
"""Name prefix of a checkpoint being written (hidden; removed if its writer died)."""
SUMMARY = "summary.json"
OLD_LAYOUT_MARKERS = ("checkpoint", "checkpoint.old", "trainer.json", "train_summary.json")
"""What a run folder of s2p-gym before 0.1.0 holds in place of ``checkpoints/``."""


@dataclass
class RunConfig(ComputeConfig):
    """Where a training run lives and what it runs on (the same for every trainer): its
    folder and schedule beside the compute settings every command shares."""

    out: str = "runs/run"
    """Run folder: checkpoints, logs, the trained model and ``summary.json``. A trainer's
    default names what it trains on: ``{dataset}`` (or ``{task}``) in it is filled in."""
    resume: bool = False
    """Continue the run in ``out`` from its newest checkpoint instead of refusing to touch it."""
    max_minutes: float | None = None
    """Stop after this many minutes of training, with a checkpoint at the last step (a run on a
    lent machine, a CI smoke test); ``--resume`` continues it. Unset: until the last step."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.out:
            raise ValueError("out must name a folder, e.g. runs/generator/cheetah-run.")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"max_minutes must be > 0 (or unset), got {self.max_minutes}.")

    def filled(self, **values: str) -> RunConfig:
        """This config with each ``{name}`` in ``out`` replaced by ``values[name]``."""
        out = self.out
        for name, value in values.items():
            out = out.replace(f"{{{name}}}", value)
        return dataclasses.replace(self, out=out)


def _step_folder(step: int) -> str:
    return f"step_{step:09d}"


def _folder_step(path: Path) -> int | None:
    name = path.name
    if not name.startswith("step_") or not name[5:].isdigit():
        return None
    return int(name[5:])


class Run:
    """One training run's folder; see the module docstring.

    Args:
        config: the run's folder, resume flag, device and threads.
        name: what trains (progress bar and error messages).
        checkpoint_marker: a file every complete checkpoint holds (e.g. ``trainer.json``);
            it tells a run folder with a checkpoint from one without.
        autocasts: whether the trainer runs forward passes in bf16 (see
            :func:`s2p_gym.devices.resolve_compute`).

    Raises:
        FileExistsError: ``out`` holds a checkpoint or a finished run and ``resume`` is off.
        ValueError: ``out`` is a run folder of another layout (:func:`refuse_old_layout`).
    """

    def __init__(
        self,
        config: RunConfig,
        name: str,
        checkpoint_marker: str,
        autocasts: bool = True,
    ) -> None:
        self.config, self.name, self.marker = config, name, checkpoint_marker
        self.out = Path(config.out)
        device = distributed.init(resolve_device(config.device))
        self.compute = resolve_compute(config, device, autocasts)
        """The resolved device, precision and threads (applied to this process)."""
        self.device = self.compute.device
        self.precision = self.compute.precision
        """``fp32`` or ``bf16``: the precision of the trainer's autocast."""
        self.is_main = distributed.is_main()
        """Whether this process writes the run's files: always, but under torchrun only rank 0
        (:mod:`s2p_gym.training.distributed`); a trainer guards its own files with it."""
        self._remove_dead_staging()
        existing = self.latest_checkpoint()
        if existing is not None and not config.resume:
            raise FileExistsError(
                f"{self.out} holds a {name} run (checkpoint {existing}); pass --resume to "
                "continue it, or choose another --out."
            )
        self.checkpoint: Path | None = existing if config.resume else None
        """The checkpoint to resume from (None: a fresh run)."""
        self.out.mkdir(parents=True, exist_ok=True)
        self._started = time.perf_counter()
        self._first_step: int | None = None
        self._last_step = 0
        self.final_step = False
        """Whether the step :meth:`steps` just yielded is the run's last: checkpoint it."""

    def distribute(self, optimizers: Iterable, seed: int, step: int) -> None:
        """Joins a trainer's optimisers to torchrun's ranks (nothing on one process): their
        gradients are averaged over the ranks before every step, and each rank draws the
        noise inside updates from its own torch RNG stream of ``seed`` and ``step``. Call it
        after the weights are built or restored (:mod:`s2p_gym.training.distributed`)."""
        distributed.synchronise(optimizers)
        distributed.reseed_per_rank(seed, step)

    # Checkpoints -------------------------------------------------------------------------

    def latest_checkpoint(self) -> Path | None:
        """The newest complete checkpoint folder of the run."""
        return latest_checkpoint(self.out, self.marker)

    def save_checkpoint(self, step: int, write: Callable[[Path], None]) -> Path:
        """Calls ``write(folder)`` on an empty staging folder, then publishes it as the
        checkpoint of ``step`` with one rename and deletes the older checkpoints (rank 0
        alone under torchrun: the ranks hold the same weights)."""
        root = self.out / CHECKPOINTS
        if not self.is_main:
            return root / _step_folder(step)
        root.mkdir(parents=True, exist_ok=True)
        staging = root / f"{STAGING_PREFIX}{os.getpid()}-{_step_folder(step)}"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
        try:
            write(staging)
            if not (staging / self.marker).is_file():
                raise RuntimeError(
                    f"The {self.name} checkpoint writer did not write {self.marker}."
                )
            target = root / _step_folder(step)
            if target.exists():  # the same step saved again (e.g. a resumed final step)
                shutil.rmtree(target)
            staging.rename(target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        for path in root.iterdir():
            old = _folder_step(path)
            if old is not None and path != target:
                shutil.rmtree(path, ignore_errors=True)
        return target

    def _remove_dead_staging(self) -> None:
        """Deletes staging folders whose writing process is gone (a crash mid-checkpoint)."""
        root = self.out / CHECKPOINTS
        if not root.is_dir():
            return
        for path in root.glob(f"{STAGING_PREFIX}*"):
            pid = writer_pid(path.name, STAGING_PREFIX)
            if pid is None or not process_alive(pid):
                shutil.rmtree(path, ignore_errors=True)

    # Logs, progress, summary --------------------------------------------------------------

    def log(self, name: str, row: Mapping[str, Any]) -> None:
        """Appends ``row`` to ``<out>/<name>.csv`` (new columns widen the file, see
        :func:`s2p_gym.io.append_csv_row`); rank 0 alone under torchrun, whose ranks log the
        same steps."""
        if not self.is_main:
            return
        append_csv_row(self.out / f"{name}.csv", list(row), list(row.values()))

    def steps(self, total: int | None, initial: int = 0, unit: str = "step") -> Iterator[int]:
        """Yields the 1-based steps ``initial + 1 .. total`` under a progress bar; use
        :meth:`postfix` and :meth:`write` to show figures beside it.

        ``total`` None yields steps until the caller breaks (a trainer that stops early).
        A step the caller breaks out of counts as done (in :meth:`finish`). With
        ``max_minutes``, the first step begun after the time is up is the last one:
        :attr:`final_step` tells the trainer to checkpoint it."""
        import itertools

        from tqdm import tqdm

        self._first_step, self._last_step = initial, initial
        self._started = time.perf_counter()
        minutes = self.config.max_minutes
        deadline = None if minutes is None else self._started + 60 * minutes
        self._bar = tqdm(
            total=total, initial=initial, desc=self.name, unit=unit, disable=not self.is_main
        )
        steps = itertools.count(initial + 1) if total is None else range(initial + 1, total + 1)
        try:
            for step in steps:
                # Ranks stop at the same step, or the others would wait for it forever.
                out_of_time = deadline is not None and agree(time.perf_counter() >= deadline)
                self.final_step = step == total or out_of_time
                try:
                    yield step
                except GeneratorExit:  # the caller broke out of its loop after this step
                    self._last_step = step
                    self._bar.update(1)
                    raise
                self._last_step = step
                self._bar.update(1)
                if out_of_time:
                    self.write(f"{self.name}: stopped at step {step}, after {minutes:g} min.")
                    break
        finally:
            self._bar.close()

    def postfix(self, **figures: Any) -> None:
        """Shows ``figures`` (formatted) beside the progress bar."""
        self._bar.set_postfix(
            {k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in figures.items()}
        )

    def write(self, message: str) -> None:
        """Prints ``message`` above the progress bar (rank 0 alone under torchrun)."""
        if not self.is_main:
            return
        bar = getattr(self, "_bar", None)
        if bar is None:
            print(message)
        else:
            bar.write(message)

    @property
    def steps_per_s(self) -> float:
        """Steps per second of wall time since :meth:`steps` started (this process only)."""
        done = self._last_step - (self._first_step or 0)
        return done / max(time.perf_counter() - self._started, 1e-9)

    def finish(self, summary: Mapping[str, Any]) -> dict:
        """Writes ``summary.json`` (with the run's wall time, speed and device; rank 0 alone
        under torchrun) and returns it."""
        full = {
            "steps": self._last_step,
            "seconds": time.perf_counter() - self._started,
            "steps_per_s": self.steps_per_s,
            "device": str(self.device),
            "ranks": world_size(),
            "compute": self.compute.describe(),
            **summary,
        }
        if self.is_main:
            write_json(self.out / SUMMARY, full)
        return full


def refuse_old_layout(out: str | os.PathLike) -> None:
    """Refuses a run folder written by s2p-gym before 0.1.0, whose single checkpoint lay
    elsewhere than ``checkpoints/`` (:data:`OLD_LAYOUT_MARKERS`): this release reads none of
    it, so resuming or reusing it would start afresh over its files.

    Raises:
        ValueError: naming what the folder holds and what to do.
    """
    out = Path(out)
    if (out / CHECKPOINTS).is_dir():
        return
    found = [name for name in OLD_LAYOUT_MARKERS if (out / name).exists()]
    if found:
        raise ValueError(
            f"{out} is a run folder written by s2p-gym before 0.1.0 (it holds {found[0]}, not "
            f"{CHECKPOINTS}/), a layout this release does not read. Train the run again with "
            "this release, into a new --out."
        )


def latest_checkpoint(out: str | os.PathLike, marker: str) -> Path | None:
    """The newest complete checkpoint folder of the run folder ``out``, or None; for code that
    reads a run without training it (a fine-tune's source, a lineage). ``marker`` as for
    :class:`Run`.

    Raises:
        ValueError: ``out`` is a run folder of another layout (:func:`refuse_old_layout`).
    """
    out = Path(out)
    refuse_old_layout(out)
    root = out / CHECKPOINTS
    complete = []
    if root.is_dir():
        for path in root.iterdir():
            step = _folder_step(path)
            if step is not None and (path / marker).is_file():
                complete.append((step, path))
    return max(complete)[1] if complete else None


TRAINER = "trainer"
"""Name of a trainer checkpoint's files, ``trainer.safetensors``/``.json``: model, optimiser,
step, random streams (:func:`write_trainer_checkpoint`)."""


def write_trainer_checkpoint(
    folder: Path, model, optimizer, step: int, config: dict, rng, device, **extra: Any
) -> None:
    """One model and its optimiser in ``folder``: weights, optimiser state, both random
    streams, the step, the model's config, the run's ``config`` and ``extra`` figures."""
    tensors = module_to_tensors(model, "model")
    optimizer_tensors, optimizer_meta = optimizer_to_tensors(optimizer, "opt")
    random_tensors, random_meta = random_state(device, rng)
    meta = {"step": step, **extra, "model": model.config.to_dict(), "optimizer": optimizer_meta}
    meta |= {"config": config, **random_meta}
    save_tensors(folder, TRAINER, tensors | optimizer_tensors | random_tensors, meta)


def read_trainer_checkpoint(checkpoint: Path, model, optimizer, rng, device, what: str) -> dict:
    """Restores what :func:`write_trainer_checkpoint` wrote into ``model``, ``optimizer`` and
    ``rng``; returns its metadata. Refuses a checkpoint of another model (``what`` names it)."""
    tensors, saved = load_tensors(checkpoint, TRAINER)
    if saved["model"] != model.config.to_dict():
        raise ValueError(
            f"Cannot resume {checkpoint.parent.parent}: its {what} is {saved['model']}, these "
            f"arguments build {model.config.to_dict()}. Pass the run's own arguments."
        )
    model.load_state_dict(module_state_from_tensors(tensors, "model"))
    optimizer_from_tensors(optimizer, "opt", tensors, saved["optimizer"])
    restore_random_state(tensors, saved, device, rng)
    return saved
