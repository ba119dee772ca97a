"""The ``s2p-gym`` command line (also ``python -m s2p_gym``).

Every subcommand is one row of :data:`COMMANDS`: its words, a help line, its typed config and
the function that runs it. The flags are derived from the config by tyro (the docstring under
each field is its help line; see :mod:`s2p_gym.config`), so the code and ``--help`` never
disagree. Config classes and run functions are imported only for the command that runs, which
keeps ``s2p-gym --help`` quick.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

from s2p_gym.config import Positional, shown_as
from s2p_gym.data.ids import dataset_name

PROG = "s2p-gym"
USER_ERRORS = (ValueError, FileExistsError, FileNotFoundError)
"""What bad input raises (the message says what to do): printed as one line, not a traceback."""
TRACEBACK_VARIABLE = "S2P_GYM_TRACEBACK"
"""Set this environment variable to see the traceback of such an error."""


@dataclass(frozen=True)
class Command:
    """One subcommand: ``s2p-gym <words...> [flags]`` runs ``run(config)``, then ``report``."""

    words: tuple[str, ...]
    help: str
    config: str
    """``module:Class`` of the config dataclass the flags are derived from."""
    run: str
    """``module:function`` called with the parsed config; returns what ``report`` prints."""
    report: Callable[[Any, Any], None] | None = None
    """Prints the result for a person (given the result and the config)."""


def _load(target: str) -> Any:
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


# -- small configs of the commands that only list or copy ----------------------------------


@dataclass
class TasksConfig:
    """List the tasks of the table and their registered env ids."""


@dataclass
class ListDatasetsConfig:
    """Show the s2p datasets built in ``MINARI_DATASETS_PATH``."""

    markdown: bool = False
    """Print the dataset cards as a Markdown table."""


@dataclass
class ExportPolicyConfig:
    """Copy a SAC run's policies, as float16, to a folder of shipped behaviour policies."""

    run: Annotated[Positional[str], shown_as("RUN")]
    """The ``--out`` folder of ``s2p-gym train sac``."""
    destination: Annotated[Positional[str], shown_as("DESTINATION")]
    """Folder to write, e.g. the package's policy folder of the task."""
    force: bool = False
    """Replace an existing destination folder."""


@dataclass
class ZooListConfig:
    """List the pretrained models shipped with the package (and those of S2P_GYM_ZOO_PATH)."""

    markdown: bool = False
    """Print the entries as a Markdown table, with every scored set of episodes."""


@dataclass
class ZooScoreConfig:
    """Record scores on unseen episodes on an entry's card (its held-out scores stay)."""

    task: Annotated[Positional[str], shown_as("TASK")]
    """The task of the entry."""
    unseen: tuple[str, ...]
    """JSONs of ``s2p-gym evaluate generator`` on episodes no model saw in training or
    selection (built with another ``--seed``)."""


@dataclass
class ZooExportConfig:
    """Make a zoo entry of a task from a trained generator and dynamics ensemble."""

    task: Annotated[Positional[str], shown_as("TASK")]
    """The task of the table the models were trained for."""
    generator: str
    """The generator's run folder (``s2p-gym train generator --out``)."""
    dynamics: str
    """The dynamics ensemble's run folder (``s2p-gym train dynamics --out``)."""
    evaluation: str
    """The JSON of ``s2p-gym evaluate generator`` on that generator (its held-out scores)."""
    unseen: tuple[str, ...] = ()
    """More such JSONs, on episodes no model saw in training or selection (random-action and
    expert episodes built with another ``--seed``), recorded on the card by dataset."""
    share_generator: bool = False
    """``--generator`` is another entry of the same zoo whose generator this task draws with
    (same body and camera), recorded by name instead of copied."""
    strip: str | None = None
    """The real | generated | error picture of the entry in ``docs/``, recorded on its card."""
    why: str | None = None
    """Why this model was picked for users (its recipe, what it draws well or badly), recorded
    on its card."""
    destination: str | None = None
    """Zoo folder to write into; unset: the package's own zoo (a source checkout's)."""
    force: bool = False
    """Replace an existing entry of the task."""


def print_tasks(_: TasksConfig) -> None:
    """The task table, one line per task."""
    from s2p_gym.tasks import TASKS

    print(f"{'task':<20}{'env id':<26}{'repeat':>7}{'steps':>7}{'state':>7}{'expert':>8}")
    for spec in TASKS.values():
        expert = "-" if spec.expert_score is None else f"{spec.expert_score:g}"
        print(
            f"{spec.name:<20}{spec.env_id:<26}{spec.action_repeat:>7}"
            f"{spec.episode_steps:>7}{spec.state_dim:>7}{expert:>8}"
        )


def list_datasets(config: ListDatasetsConfig) -> None:
    """The built s2p datasets, one line each or as a Markdown table."""
    from s2p_gym.data.build import dataset_cards_markdown, datasets_root
    from s2p_gym.data.build import list_datasets as cards_of_built_datasets

    cards = cards_of_built_datasets()
    if not cards:
        print(f"No s2p datasets under {datasets_root()}.")
    elif config.markdown:
        print(dataset_cards_markdown(cards))
    else:
        for card in cards:
            print(
                f"{card['dataset_id']:<40}{card['steps']:>8} steps{card['episodes']:>6} episodes"
                f"  return {card['return_mean']:8.1f}  {card['size_bytes'] / 2**20:8.1f} MiB"
                f"{_version_note(card)}"
            )


def _version_note(card: dict) -> str:
    """What a built dataset's version is beside today's (:mod:`s2p_gym.data.versions`): an
    old one, or a build from before its dataset's version bump that holds a later version's
    bytes; empty for a current build."""
    from s2p_gym.data.ids import split_version
    from s2p_gym.data.versions import current_version, version_of_card

    version = split_version(card["dataset_id"])[1]
    try:
        current = current_version(card["dataset_id"])
    except (ValueError, KeyError):  # an id outside the grammar (augment --name)
        return ""
    holds = version_of_card(card)
    if version is not None and holds is not None and holds != version:
        return f"  holds v{holds}'s bytes (built before the version bump)"
    if version is not None and version < current:
        return f"  old version (current: v{current})"
    return ""


def list_zoo(config: ZooListConfig) -> None:
    """One line per zoo entry: recipe size and held-out PSNR / SSIM beside copying the
    previous real frame, over whole episodes; below it, a line for each model whose training
    data differs from what ``datasets build`` makes today (:meth:`ZooEntry.data_drift`)."""
    from s2p_gym import zoo

    entries = zoo.entries()
    if not entries:
        print(f"The zoo is empty (see {zoo.ZOO_PATH_VARIABLE} to add one's own).")
    if config.markdown:
        print(zoo.markdown_table(entries))
        return
    print(
        f"{'task':<20}{'dataset':<32}{'steps':>7}{'MB':>6}  whole episodes, PSNR / SSIM: "
        "full frame [body region] (copying the previous real frame)"
    )
    for task, entry in entries.items():
        card = entry.card
        episode = card["generator"]["held_out"]["episode"]
        print(
            f"{task:<20}{entry.dataset_id():<32}{card['generator']['steps']:>7}"
            f"{entry.size_bytes / 1e6:>6.1f}  {zoo.generator_scores(episode)} "
            f"({zoo.score_pair(episode, 'copy_prev_')})"
        )
        for problem in entry.data_drift():
            print(f"{'':<20}data drift: {problem}")


def record_zoo_scores(config: ZooScoreConfig) -> None:
    """Runs :func:`s2p_gym.zoo.export.record_unseen_scores`."""
    from s2p_gym import zoo
    from s2p_gym.zoo.export import record_unseen_scores

    entry = record_unseen_scores(config.task, config.unseen)
    print(f"recorded {len(config.unseen)} unseen evaluations on {entry.folder / zoo.CARD}")


def export_zoo_entry(config: ZooExportConfig) -> None:
    """Runs :func:`s2p_gym.zoo.export.export_entry` with the card read from the runs."""
    import shlex

    from s2p_gym.zoo import export

    card = export.card_from_runs(
        config.generator, config.dynamics, config.evaluation, config.unseen
    )
    card["strip"] = config.strip
    card["why"] = config.why
    flags = [config.task, "--generator", config.generator, "--dynamics", config.dynamics]
    flags += ["--evaluation", config.evaluation]
    flags += ["--unseen", *config.unseen] if config.unseen else []
    flags += ["--share-generator"] if config.share_generator else []
    flags += ["--strip", config.strip] if config.strip else []
    flags += ["--why", config.why] if config.why else []
    card["exported_with"] = shlex.join([PROG, "zoo", "export", *flags])
    entry = export.export_entry(
        config.task,
        config.generator,
        config.dynamics,
        card,
        config.destination,
        config.force,
        config.share_generator,
    )
    print(f"wrote {entry.folder} ({entry.size_bytes / 1e6:.1f} MB)")


def export_policy(config: ExportPolicyConfig) -> None:
    """Runs :func:`s2p_gym.policies.sac.export_policy`."""
    from s2p_gym.policies.sac import export_policy as export

    print(f"wrote {export(config.run, config.destination, config.force)}")


# -- reports ---------------------------------------------------------------------------------


def _report_card(card: dict, _config: Any = None) -> None:
    print(
        f"{card['dataset_id']}: {card['steps']} steps in {card['episodes']} episodes, "
        f"{card['size_bytes'] / 2**20:.1f} MiB, written in {card['build_seconds']:.0f} s"
    )


def _report_build(card: dict, _config: Any) -> None:
    print(
        f"{card['dataset_id']}: {card['steps']} steps, {card['episodes']} episodes, return "
        f"{card['return_mean']:.1f} +- {card['return_std']:.1f}, "
        f"{card['size_bytes'] / 2**20:.1f} MiB, built in {card['build_seconds']:.0f} s"
    )


def _report_demo(report: dict, _config: Any) -> None:
    print(f"wrote {report['config']['out']}/{{{','.join(report['files'])}}}")


def _report_sac(summary: dict, _config: Any) -> None:
    if summary.get("stopped"):
        print(
            f"{summary['task']}: stopped at step {summary['steps']} of "
            f"{summary['total_steps']}; the same command with --resume continues it"
        )
        return
    print(
        f"{summary['task']}: expert return {summary['expert_return_mean']:.1f} "
        f"+- {summary['expert_return_std']:.1f} (paper {summary['paper_expert_score']})"
    )


def _report_generator(summary: dict, _config: Any) -> None:
    print(
        f"generator: {summary['steps']} steps, {summary['images_per_s']:.0f} images/s "
        f"on {summary['device']}, losses {summary['losses']}"
    )


def _report_dynamics_errors(evaluation: dict) -> None:
    """One line per horizon: standardised state RMSE of the model and of 'no change'."""
    for horizon, errors in evaluation.items():
        figures = "  ".join(f"{name} {value:.3f}" for name, value in errors.items())
        print(f"horizon {horizon}: state RMSE (standardised) {figures}")


def _report_dynamics(summary: dict, _config: Any) -> None:
    _report_dynamics_errors(summary["evaluation"])


def _report_dynamics_evaluation(report: dict, _config: Any) -> None:
    _report_dynamics_errors(
        {
            horizon: {k: v["state_rmse_standardised"] for k, v in entry.items() if k != "starts"}
            for horizon, entry in report["horizons"].items()
        }
    )


def _report_generator_evaluation(report: dict, _config: Any) -> None:
    for group in ("episode", *(k for k in report if k.startswith("horizon_"))):
        figures = report[group]
        print(
            f"{group:>12}: PSNR {figures['psnr']:.2f} "
            f"(copy prev {figures['copy_prev_psnr']:.2f}, "
            f"copy first {figures['copy_first_psnr']:.2f})  SSIM {figures['ssim']:.3f}"
        )


def _report_augment(card: dict, _config: Any) -> None:
    _report_card(card)
    print(
        f"  reward {card['reward_mean']:.3f} (raw {card['raw_reward_mean']:.3f}), "
        f"uncertainty {card['uncertainty_mean']:.3f}, {card['transitions_per_s']:.0f} "
        "transitions/s"
    )


def _report_cards(cards: dict, _config: Any) -> None:
    for card in cards.values():
        _report_card(card)


def _report_latent(summary: dict, config: Any) -> None:
    print(
        f"latent: {summary['steps']} steps; held-out -ELBO "
        f"{summary.get('holdout_neg_elbo_per_frame', float('nan')):.1f} per frame, "
        f"reconstruction PSNR {summary.get('holdout_psnr', float('nan')):.2f} dB "
        f"-> {config.run.out}"
    )


def _report_state_encoder(summary: dict, config: Any) -> None:
    print(
        f"state encoder: {summary['steps']} steps; held-out R^2 mean "
        f"{summary.get('holdout_r2_mean', float('nan')):.3f} (lowest "
        f"{summary.get('holdout_r2_min', float('nan')):.3f}) -> {config.run.out}"
    )


def _report_eta(summary: dict, config: Any) -> None:
    score = summary.get("final_normalized_score")
    print(
        f"eta: {summary['steps']} steps of {summary['algo'].upper()} on states, return "
        f"{summary['final_return_mean']:.1f}"
        + ("" if score is None else f" (normalised {score:.1f})")
        + f" -> {config.run.filled(dataset=dataset_name(config.dataset)).out}"
    )


def _report_experiment(_result: Any, config: Any) -> None:
    print((config.out_dir() / "results.md").read_text())


COMMANDS: tuple[Command, ...] = (
    Command(
        ("demo",),
        "Run the S2P pipeline end to end on a small task and report what it gives.",
        "s2p_gym.demo:DemoConfig",
        "s2p_gym.demo:run_demo",
        _report_demo,
    ),
    Command(("tasks",), TasksConfig.__doc__, "s2p_gym.cli:TasksConfig", "s2p_gym.cli:print_tasks"),
    Command(
        ("datasets", "build"),
        "Build the offline dataset s2p/<task>-<kind> (Minari).",
        "s2p_gym.data.build:BuildConfig",
        "s2p_gym.data.build:build_dataset",
        _report_build,
    ),
    Command(
        ("datasets", "list"),
        ListDatasetsConfig.__doc__,
        "s2p_gym.cli:ListDatasetsConfig",
        "s2p_gym.cli:list_datasets",
    ),
    Command(
        ("zoo", "list"), ZooListConfig.__doc__, "s2p_gym.cli:ZooListConfig", "s2p_gym.cli:list_zoo"
    ),
    Command(
        ("zoo", "score"),
        ZooScoreConfig.__doc__,
        "s2p_gym.cli:ZooScoreConfig",
        "s2p_gym.cli:record_zoo_scores",
    ),
    Command(
        ("zoo", "export"),
        ZooExportConfig.__doc__,
        "s2p_gym.cli:ZooExportConfig",
        "s2p_gym.cli:export_zoo_entry",
    ),
    Command(
        ("train", "sac"),
        "State-based SAC: the behaviour policies of the expert and mixed datasets.",
        "s2p_gym.policies.sac:SACConfig",
        "s2p_gym.policies.sac:train",
        _report_sac,
    ),
    Command(
        ("export-policy",),
        ExportPolicyConfig.__doc__,
        "s2p_gym.cli:ExportPolicyConfig",
        "s2p_gym.cli:export_policy",
    ),
    Command(
        ("train", "generator"),
        "The S2P generator I_t = G(s_t, I_t-1).",
        "s2p_gym.training.generator:GeneratorTrainConfig",
        "s2p_gym.training.generator:train",
        _report_generator,
    ),
    Command(
        ("train", "latent"),
        "The SLAC-style latent model whose space the offline learners train in.",
        "s2p_gym.training.latent:LatentTrainConfig",
        "s2p_gym.training.latent:train",
        _report_latent,
    ),
    Command(
        ("train", "state-encoder"),
        "The state encoder: the other representation the offline learners can train in.",
        "s2p_gym.training.state_encoder:StateEncoderTrainConfig",
        "s2p_gym.training.state_encoder:train",
        _report_state_encoder,
    ),
    Command(
        ("train", "eta"),
        "The state-based offline policy that rolls out a random dataset's augmentation.",
        "s2p_gym.offline.state_policy:StatePolicyConfig",
        "s2p_gym.offline.state_policy:train_state_policy",
        _report_eta,
    ),
    Command(
        ("train", "dynamics"),
        "The probabilistic dynamics ensemble of S2P's state model.",
        "s2p_gym.training.dynamics:DynamicsTrainConfig",
        "s2p_gym.training.dynamics:train",
        _report_dynamics,
    ),
    Command(
        ("evaluate", "generator"),
        "PSNR/SSIM of recurrent generation on held-out episodes, beside copy baselines.",
        "s2p_gym.evaluation.generator_quality:EvaluateGeneratorConfig",
        "s2p_gym.evaluation.generator_quality:evaluate_generator",
        _report_generator_evaluation,
    ),
    Command(
        ("evaluate", "dynamics"),
        "Rollout error of the dynamics ensemble against 'the state does not change'.",
        "s2p_gym.training.dynamics:DynamicsEvaluateConfig",
        "s2p_gym.training.dynamics:evaluate_checkpoint",
        _report_dynamics_evaluation,
    ),
    Command(
        ("augment",),
        "S2P augmentation (the paper's Algorithm 1) of a dataset with imagined transitions.",
        "s2p_gym.augment:AugmentConfig",
        "s2p_gym.augment:augment",
        _report_augment,
    ),
    Command(
        ("zero-shot", "cheetah-jump"),
        "Relabel a cheetah-run dataset for jumping and augment it from high states.",
        "s2p_gym.zero_shot:CheetahJumpConfig",
        "s2p_gym.zero_shot:cheetah_jump",
        _report_cards,
    ),
    Command(
        ("zero-shot", "walker-run"),
        "Pixels for walker-run states, drawn by a walker-walk generator.",
        "s2p_gym.zero_shot:WalkerRunConfig",
        "s2p_gym.zero_shot:walker_run",
        _report_card,
    ),
    Command(
        ("experiment",),
        "One cell of the paper's Table 1: real vs real + S2P data, over seeds.",
        "s2p_gym.offline.experiment:ExperimentConfig",
        "s2p_gym.offline.experiment:run_experiment",
        _report_experiment,
    ),
)


def _usage(prefix: tuple[str, ...] = ()) -> str:
    """The list of subcommands (under ``prefix``), one line each."""
    rows = [c for c in COMMANDS if c.words[: len(prefix)] == prefix]
    width = max(len(" ".join(c.words)) for c in rows) + 2
    lines = [f"usage: {PROG} {' '.join(prefix) + ' ' if prefix else ''}<command> [--help]", ""]
    lines += [f"  {' '.join(c.words):<{width}}{c.help}" for c in rows]
    lines += ["", f"`{PROG} <command> --help` lists the command's flags."]
    return "\n".join(lines)


def find_command(argv: Sequence[str]) -> tuple[Command | None, list[str]]:
    """The command whose words start ``argv`` (None if none does) and the remaining flags."""
    for command in sorted(COMMANDS, key=lambda c: -len(c.words)):
        if tuple(argv[: len(command.words)]) == command.words:
            return command, list(argv[len(command.words) :])
    return None, list(argv)


def _join_wrapped_lines(text: str) -> str:
    """A docstring as paragraphs, each on one line.

    tyro keeps the line break before every continuation line that starts with a space, which
    every field docstring wrapped at the field's indentation does, so help texts would keep
    the source's wrapping inside the table's narrower column.
    """
    paragraphs = re.split(r"\n\s*\n", inspect.cleandoc(text))
    return "\n\n".join(" ".join(paragraph.split()) for paragraph in paragraphs)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``s2p-gym`` script; returns the exit status."""
    import tyro
    import tyro._strings

    tyro._strings.remove_single_line_breaks = _join_wrapped_lines

    argv = list(sys.argv[1:] if argv is None else argv)
    command, flags = find_command(argv)
    if command is None:
        first = argv[0] if argv and not argv[0].startswith("-") else None
        prefix = (first,) if any(c.words[0] == first for c in COMMANDS) else ()
        if not argv or "-h" in argv or "--help" in argv:
            print(_usage(prefix))
            return 0
        print(_usage(prefix), file=sys.stderr)
        print(f"\n{PROG}: {' '.join(argv)!r} is not a command.", file=sys.stderr)
        return 2
    prog = f"{PROG} {' '.join(command.words)}"
    from s2p_gym.training import distributed  # imports torch: not before a command runs

    try:
        config = tyro.cli(_load(command.config), args=flags, prog=prog, description=command.help)
        result = _load(command.run)(config)
        distributed.shutdown()  # under torchrun: every rank waits for rank 0's last writes
    except USER_ERRORS as error:
        if os.environ.get(TRACEBACK_VARIABLE):
            raise
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    # Under torchrun, rank 0 holds the run's figures and reports them.
    if command.report is not None and distributed.is_main():
        command.report(result, config)
    return 0


if __name__ == "__main__":
    sys.exit(main())
