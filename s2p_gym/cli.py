"""The ``s2p-gym`` command line."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
import textwrap
from collections.abc import Sequence


def field_docstrings(config_class: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string literal under each field), by name.

    Python keeps no such docstrings at run time, so they are read from the class's source; a
    class without source (e.g. built in a REPL) gets no help texts rather than an error.
    """
    try:
        source = textwrap.dedent(inspect.getsource(config_class))
    except (OSError, TypeError):
        return {}
    class_node = ast.parse(source).body[0]
    docs: dict[str, str] = {}
    body = getattr(class_node, "body", [])
    for statement, following in zip(body, body[1:], strict=False):
        if not (isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name)):
            continue
        if (
            isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[statement.target.id] = " ".join(following.value.value.split())
    return docs


def _add_dataclass_arguments(
    parser: argparse.ArgumentParser, config_class: type, skip: tuple[str, ...] = ()
) -> None:
    """Turns each field of a config dataclass into a ``--flag`` with its default; the field's
    docstring is the flag's help text, so ``--help`` and the code never disagree."""
    defaults = config_class()
    docs = field_docstrings(config_class)
    for field in dataclasses.fields(config_class):
        if field.name in skip:
            continue
        default = getattr(defaults, field.name)
        flag = "--" + field.name.replace("_", "-")
        # argparse treats "%" as a format character in help texts.
        help_text = docs.get(field.name, "").replace("%", "%%")
        help_text = f"{help_text} (default: {default!r})".strip()
        if isinstance(default, bool):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=help_text
            )
        else:
            parser.add_argument(flag, type=type(default), default=default, help=help_text)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``s2p-gym`` and its subcommands."""
    from s2p_gym.demo import DemoConfig

    parser = argparse.ArgumentParser(
        prog="s2p-gym", description="S2P data augmentation for pixel-based offline RL."
    )
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser("demo", help="Roll a real S2P pixel env and save its frames.")
    _add_dataclass_arguments(demo, DemoConfig)
    commands.add_parser("tasks", help="List the tasks and their registered env ids.")
    datasets = commands.add_parser("datasets", help="Build and list offline datasets.")
    dataset_commands = datasets.add_subparsers(dest="action", required=True)
    from s2p_gym.data.build import BuildConfig

    build = dataset_commands.add_parser("build", help="Build s2p/<task>-<kind> (Minari).")
    build.add_argument("name", help="<task>-<kind>, e.g. walker-walk-mixed")
    _add_dataclass_arguments(build, BuildConfig, skip=("name",))
    listing = dataset_commands.add_parser("list", help="Show the s2p datasets built here.")
    listing.add_argument("--markdown", action="store_true", help="print the cards as a table")
    train = commands.add_parser("train", help="Train a model.").add_subparsers(
        dest="model", required=True
    )
    from s2p_gym.policies.sac import SACConfig

    _add_dataclass_arguments(
        train.add_parser("sac", help="State-based SAC: the behaviour policies."), SACConfig
    )
    export = commands.add_parser(
        "export-policy", help="Copy a SAC run's policies (float16) to datasets/policies/<task>."
    )
    export.add_argument("run", help="the --out folder of `s2p-gym train sac`")
    export.add_argument("destination", help="e.g. datasets/policies/reacher-easy")
    export.add_argument("--force", action="store_true", help="replace an existing folder")
    from s2p_gym.training.generator import GeneratorTrainConfig

    _add_dataclass_arguments(
        train.add_parser("generator", help="The S2P generator I_t = G(s_t, I_t-1)."),
        GeneratorTrainConfig,
    )
    from s2p_gym.training.dynamics import DynamicsEvaluateConfig, DynamicsTrainConfig

    _add_dataclass_arguments(
        train.add_parser("dynamics", help="The probabilistic dynamics ensemble (N = 7)."),
        DynamicsTrainConfig,
    )
    evaluate = commands.add_parser("evaluate", help="Evaluate a model.").add_subparsers(
        dest="model", required=True
    )
    _add_dataclass_arguments(
        evaluate.add_parser("dynamics", help="Rollout error vs 'the state does not change'."),
        DynamicsEvaluateConfig,
    )
    from s2p_gym.evaluation.generator_quality import EvaluateGeneratorConfig

    _add_dataclass_arguments(
        evaluate.add_parser("generator", help="PSNR/SSIM of recurrent generation."),
        EvaluateGeneratorConfig,
    )
    from s2p_gym.augment import AugmentConfig

    _add_dataclass_arguments(
        commands.add_parser("augment", help="S2P augmentation (Algorithm 1) of a dataset."),
        AugmentConfig,
    )
    zero_shot = commands.add_parser("zero-shot", help="Pixel data for the zero-shot tasks.")
    zero_shot_tasks = zero_shot.add_subparsers(dest="task", required=True)
    from s2p_gym.zero_shot import CheetahJumpConfig, WalkerRunConfig

    _add_dataclass_arguments(
        zero_shot_tasks.add_parser(
            "cheetah-jump", help="Relabel a cheetah-run dataset and augment from high states."
        ),
        CheetahJumpConfig,
    )
    _add_dataclass_arguments(
        zero_shot_tasks.add_parser(
            "walker-run", help="Pixels for walker-run states by a walker-walk generator."
        ),
        WalkerRunConfig,
    )
    from s2p_gym.offline.experiment import ExperimentConfig

    experiment = commands.add_parser(
        "experiment", help="One cell of the paper's Table 1: real vs real + S2P, over seeds."
    )
    experiment.add_argument("dataset", help="e.g. s2p/reacher-easy-random")
    _add_dataclass_arguments(experiment, ExperimentConfig, skip=("dataset",))
    return parser


def _print_card(card: dict) -> None:
    print(
        f"{card['dataset_id']}: {card['steps']} steps in {card['episodes']} episodes, "
        f"{card['size_bytes'] / 2**20:.1f} MiB, written in {card['build_seconds']:.0f} s"
    )


def _print_tasks() -> None:
    from s2p_gym.tasks import TASKS

    print(f"{'task':<20}{'env id':<26}{'repeat':>7}{'steps':>7}{'state':>7}{'expert':>8}")
    for spec in TASKS.values():
        expert = "-" if spec.expert_score is None else f"{spec.expert_score:g}"
        print(
            f"{spec.name:<20}{spec.env_id:<26}{spec.action_repeat:>7}"
            f"{spec.episode_steps:>7}{spec.state_dim:>7}{expert:>8}"
        )


def _datasets(arguments: dict) -> None:
    from s2p_gym.data.build import (
        BuildConfig,
        build_dataset,
        dataset_cards_markdown,
        datasets_root,
        list_datasets,
    )

    action = arguments.pop("action")
    if action == "build":
        card = build_dataset(BuildConfig(**arguments))
        print(
            f"{card['dataset_id']}: {card['steps']} steps, {card['episodes']} episodes, return "
            f"{card['return_mean']:.1f} +- {card['return_std']:.1f}, "
            f"{card['size_bytes'] / 2**20:.1f} MiB, built in {card['build_seconds']:.0f} s"
        )
        return
    cards = list_datasets()
    if not cards:
        print(f"No s2p datasets under {datasets_root()}.")
    elif arguments["markdown"]:
        print(dataset_cards_markdown(cards))
    for card in [] if arguments["markdown"] else cards:
        print(
            f"{card['dataset_id']:<40}{card['steps']:>8} steps{card['episodes']:>6} episodes  "
            f"return {card['return_mean']:8.1f}  {card['size_bytes'] / 2**20:8.1f} MiB"
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``s2p-gym`` script."""
    arguments = vars(build_parser().parse_args(argv))
    command = arguments.pop("command")
    if command == "demo":
        from s2p_gym.demo import DemoConfig, run_demo

        report = run_demo(DemoConfig(**arguments))
        print(f"wrote {report['config']['out']}/{{{','.join(report['files'])}}}")
    elif command == "tasks":
        _print_tasks()
    elif command == "datasets":
        _datasets(arguments)
    elif command == "train":
        model = arguments.pop("model")
        if model == "sac":
            from s2p_gym.policies.sac import SACConfig, train

            summary = train(SACConfig(**arguments))
            print(
                f"{summary['task']}: expert return {summary['expert_return_mean']:.1f} "
                f"+- {summary['expert_return_std']:.1f} (paper {summary['paper_expert_score']})"
            )
        elif model == "generator":
            from s2p_gym.training.generator import GeneratorTrainConfig
            from s2p_gym.training.generator import train as train_generator

            summary = train_generator(GeneratorTrainConfig(**arguments))
            print(
                f"generator: {summary['steps']} steps, {summary['images_per_s']:.0f} images/s "
                f"on {summary['device']}, losses {summary['losses']}"
            )
        elif model == "dynamics":
            from s2p_gym.training.dynamics import DynamicsTrainConfig
            from s2p_gym.training.dynamics import train as train_dynamics

            summary = train_dynamics(DynamicsTrainConfig(**arguments))
            _print_dynamics_evaluation(summary["evaluation"])
    elif command == "export-policy":
        from s2p_gym.policies.sac import export_policy

        written = export_policy(arguments["run"], arguments["destination"], arguments["force"])
        print(f"wrote {written}")
    elif command == "evaluate" and arguments.pop("model") == "dynamics":
        from s2p_gym.training.dynamics import DynamicsEvaluateConfig, evaluate_checkpoint

        report = evaluate_checkpoint(DynamicsEvaluateConfig(**arguments))
        _print_dynamics_evaluation(
            {
                h: {k: v["state_rmse_standardised"] for k, v in entry.items() if k != "starts"}
                for h, entry in report["horizons"].items()
            }
        )
    elif command == "evaluate":
        from s2p_gym.evaluation.generator_quality import (
            EvaluateGeneratorConfig,
            evaluate_generator,
        )

        report = evaluate_generator(EvaluateGeneratorConfig(**arguments))
        for group in ("episode", *(k for k in report if k.startswith("horizon_"))):
            figures = report[group]
            print(
                f"{group:>12}: PSNR {figures['psnr']:.2f} "
                f"(copy prev {figures['copy_prev_psnr']:.2f}, "
                f"copy first {figures['copy_first_psnr']:.2f})  SSIM {figures['ssim']:.3f}"
            )
    elif command == "augment":
        from s2p_gym.augment import AugmentConfig, augment

        card = augment(AugmentConfig(**arguments))
        _print_card(card)
        print(
            f"  reward {card['reward_mean']:.3f} (raw {card['raw_reward_mean']:.3f}), "
            f"uncertainty {card['uncertainty_mean']:.3f}, {card['transitions_per_s']:.0f} "
            "transitions/s"
        )
    elif command == "experiment":
        from s2p_gym.offline.experiment import ExperimentConfig, run_experiment

        config = ExperimentConfig(**arguments)
        run_experiment(config)
        print((config.out_dir() / "results.md").read_text())
    elif command == "zero-shot":
        from s2p_gym import zero_shot

        if arguments.pop("task") == "cheetah-jump":
            cards = zero_shot.cheetah_jump(zero_shot.CheetahJumpConfig(**arguments))
            _print_card(cards["relabelled"])
            _print_card(cards["augmented"])
        else:
            _print_card(zero_shot.walker_run(zero_shot.WalkerRunConfig(**arguments)))
    return 0


def _print_dynamics_evaluation(evaluation: dict) -> None:
    """One line per horizon: standardised state RMSE of the model and of 'no change'."""
    for horizon, errors in evaluation.items():
        figures = "  ".join(f"{name} {value:.3f}" for name, value in errors.items())
        print(f"horizon {horizon}: state RMSE (standardised) {figures}")


if __name__ == "__main__":
    sys.exit(main())
