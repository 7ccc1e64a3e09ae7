"""What a change head adds to a trained model's detection (prints; asserts nothing).

    python benchmarks/bench_change_head.py --model secbad_ppo:logs/.../SeCBAD-CheetahVel-v0.zip \\
        --env SeCBAD-CheetahVel-v0 --save-dir logs/heads --n-episodes 20 --seed 100 --hold-margin 0.5

For each saved SeCBAD-family model: :meth:`~sb3_secbad.SeCBADPPO.fit_change_head` gives it a change
head trained alone on the model's own rollouts (``--timesteps`` env steps on 8 training envs seeded
from 5000, the model's own wrappers and segment source; ``--updates`` Adam steps of the head; the
policy, the encoder and the decoders are untouched). The copy is saved as ``--save-dir``
``LABEL/ENV.zip``, beside the run's config and statistics, and both are measured as
``bench_detection_by_change.py`` measures a model, on the same seeded episodes: the trajectory
posterior by Eq. 6 alone (``change_evidence=False``) and with the head, each beside the detection
bound on its own episodes (the bound is privileged: the env's reward function).
"""

import argparse
import json
import pathlib
import shutil
import sys
import time

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import bench_detection_by_change as detection  # noqa: E402
from rl_zoo3.utils import create_test_env  # noqa: E402

from sb3_secbad import ALGOS  # noqa: E402
from sb3_secbad.cli import evaluate  # noqa: E402
from sb3_secbad.provenance import code_commit  # noqa: E402

#: the first seed of the envs the head's rollouts come from (apart from validation and test episodes)
FIT_SEED = 5000


def fit_head(algo: str, path: pathlib.Path, env_id: str, timesteps: int, updates: int, save: pathlib.Path) -> dict:
    """A copy of the model at ``path`` with a change head fitted on its own rollouts, saved at ``save``."""
    hyperparams, stats_path = evaluate.saved_hyperparams(algo, env_id, path)
    env = create_test_env(
        env_id, n_envs=8, stats_path=stats_path, seed=FIT_SEED, should_render=False, hyperparams=dict(hyperparams)
    )
    model = ALGOS[algo].load(path, env=env, device="cpu")
    started = time.time()
    terms = model.fit_change_head(timesteps, updates)
    model.save(save)
    env.close()
    return {**terms, "n_episodes": len(model.vae_buffer), "seconds": time.time() - started}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", required=True, help="[LABEL=]ALGO:PATH (repeatable)")
    parser.add_argument("--env", required=True)
    parser.add_argument("--save-dir", required=True, help="the models with their heads go here (LABEL/ENV.zip)")
    parser.add_argument("--timesteps", type=int, default=120_000, help="env steps of the model's own rollouts")
    parser.add_argument("--updates", type=int, default=3000, help="Adam steps of the head")
    detection.add_measurement_arguments(parser)
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    commit = code_commit()
    save_dir = pathlib.Path(args.save_dir)
    save_dir.mkdir(parents=True, exist_ok=True)
    results, fits = {}, {}
    for item in args.model:
        label, spec = evaluate.split_label(item)
        label = label or pathlib.Path(spec).stem
        algo, path = spec.split(":", 1)
        # in rl-zoo3's layout, beside a copy of the run's config and statistics, so that it is
        # evaluated in the env it was trained on
        saved = save_dir / label / f"{args.env}.zip"
        run_config = pathlib.Path(path).parent / args.env
        if run_config.is_dir():
            shutil.copytree(run_config, saved.parent / args.env, dirs_exist_ok=True)
        fits[label] = fit_head(algo, pathlib.Path(path), args.env, args.timesteps, args.updates, saved)
        print(
            f"{label}: head fitted on {fits[label]['n_episodes']} episodes in {fits[label]['seconds']:.0f} s, "
            f"cross-entropy {fits[label]['change_head_loss']:.4f}"
        )
        for name, load_kwargs in ((f"{label}, Eq. 6 alone", {"change_evidence": False}), (f"{label} + head", {})):
            results[name] = detection.measure_with(args, algo, saved, load_kwargs)
    detection.print_results(results, args.hold_margin)
    if args.json:
        output = {
            **detection.measurement_settings(args),
            "timesteps": args.timesteps,
            "updates": args.updates,
            "fit_seed": FIT_SEED,
            "commit": commit,
            "fits": fits,
            "results": results,
        }
        pathlib.Path(args.json).write_text(json.dumps(output, indent=2))


if __name__ == "__main__":
    main()
