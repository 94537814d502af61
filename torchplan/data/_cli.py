"""``torchplan data generate``: a dataset of expert episodes, on Ray or in one process."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main"]


def _parser(prog: str) -> argparse.ArgumentParser:
    from torchplan.envs import ENV_IDS

    p = argparse.ArgumentParser(
        prog=prog,
        description=(
            "Generate expert episodes (planned by the environment's PRM, rolled out by its "
            "expert) as a Minari dataset under OUT; rerun the same command to resume."
        ),
    )
    p.add_argument("--env", default="torchplan/PandaReach-v0", choices=ENV_IDS)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--shards", type=int, default=8, help="units of work, retry and resumption")
    p.add_argument("--out", required=True, help="the Minari datasets root (MINARI_DATASETS_PATH)")
    p.add_argument("--dataset-id", default=None, help="default: torchplan/<env>/expert-v0")
    p.add_argument("--seed", type=int, default=0, help="episode g uses environment seed seed+g")
    p.add_argument("--batch-size", type=int, default=64, help="environments planned together")
    p.add_argument("--level", type=int, default=None, help="the task level (0 easy ... 2 hard)")
    p.add_argument("--env-kwargs", default="{}", help="more environment arguments, as JSON")
    p.add_argument("--device", default="auto", help="'auto' (a GPU when a worker has one)")
    p.add_argument("--address", default=None, help="a Ray cluster to join ('auto': the local)")
    p.add_argument("--no-ray", action="store_true", help="run the shards in this process")
    p.add_argument("--retries", type=int, default=3, help="retries of a failed shard task")
    p.add_argument("--keep-shards", action="store_true", help="keep shard files after merging")
    p.add_argument("--threads", type=int, default=0, help="torch threads here (0: keep)")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None, prog: str = "torchplan data generate") -> int:
    args = _parser(prog).parse_args(argv)
    from torchplan.data._extras import has
    from torchplan.data._generate import GenerateConfig, generate
    from torchplan.errors import InputError

    try:
        kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as exc:
        print(f"{prog}: --env-kwargs is not JSON: {exc}", file=sys.stderr)
        return 2
    if args.level is not None:
        kwargs["level"] = args.level
    if args.threads > 0:  # this process's shards; a Ray task runs one thread
        import torch

        torch.set_num_threads(args.threads)
    use_ray = not args.no_ray and has("ray")
    if not args.no_ray and not use_ray:
        print(f"{prog}: ray is not installed; running in one process", file=sys.stderr)
    try:
        config = GenerateConfig(
            env_id=args.env,
            episodes=args.episodes,
            shards=args.shards,
            seed=args.seed,
            batch_size=args.batch_size,
            env_kwargs=kwargs,
            dataset_id=args.dataset_id,
            device=args.device,
            retries=args.retries,
        )
        report = generate(
            args.out,
            config,
            use_ray=use_ray,
            address=args.address,
            progress=not args.no_progress,
            keep_shards=args.keep_shards,
        )
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:  # no Ray cluster at --address
        print(f"{prog}: could not join the Ray cluster at {args.address!r}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"\n{prog}: interrupted; the shards written are kept: rerun the same command to resume",
            file=sys.stderr,
        )
        return 130
    s = report.summary
    print(
        f"{report.dataset_id}: {report.episodes} episodes, {report.steps} steps in "
        f"{report.seconds:.1f} s ({report.shards_run} shards run, {report.shards_skipped} "
        f"already written); plan status {s['status']}; expert success {s['success_rate']:.3f}"
    )
    print(
        f"load with MINARI_DATASETS_PATH={args.out} and minari.load_dataset({report.dataset_id!r})"
    )
    return 0
