"""Training one cell of the study (algorithm × env × variant × seed) at the nominal context."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from benchmarks._io import command_line, cpu_kind, machine, write_json_atomic
from benchmarks.registry import DEFAULT_PILCO_POLICY, ENV_DT

__all__ = ["ENV_DT", "train_pilco"]  # ENV_DT lives in the registry; kept here for importers


def _solved(row: dict[str, Any], target: float) -> bool:
    """Whether an episode's row passed the stopping test (random episodes have none)."""
    return "success_strict" in row and row["success_strict"] >= target


def train_pilco(
    env_id: str,
    variant: str,
    seed: int,
    cfg: dict[str, Any],
    folder: Path,
    log_prefix: str = "",
    tensorboard: bool = False,
    context: dict[str, float] | None = None,
    parallel_restarts: bool = False,
) -> dict[str, Any]:
    """Train PILCO (``variant="natural"``) or Π-PILCO (``"pi"``) episode by episode.

    After each learned episode the strict success rate (docs/benchmarks.md, "Protocol") is
    measured at the nominal context (or ``context``) on ``cfg["eval"]`` episodes; training
    stops once it reaches ``cfg["train"]["success_target"]`` or after
    ``cfg["train"]["max_episodes"]``. The start states of that stopping test are drawn with
    ``cfg["train"]["stop_seed"]`` when it is set (held out from the evaluation's), else with
    the evaluation's seed ``cfg["eval"]["seed"]`` (the committed study's protocol); the seed
    used is recorded as ``stop_seed`` in ``train.json``. The strict success is also logged
    to TensorBoard as ``eval/strict_success_c_train`` at the episode's step.
    ``train.json`` keeps the wall seconds of training (``train_wall_seconds``: real
    episodes, GP fits, policy optimisation), of the stopping tests (``test_wall_seconds``)
    and their sum (``wall_seconds``), in total and per episode.
    Writes ``folder/model.zip`` and ``folder/train.json`` (atomically); if ``train.json``
    exists the run is not repeated and its record is returned. After every episode a
    checkpoint goes to ``folder/checkpoint`` (:mod:`benchmarks.train_checkpoint`): a run
    stopped between episodes resumes from its last one, and ends as it would have without
    the stop. The checkpoint is removed with the run's own files written.

    :param env_id: contextual env id.
    :param variant: ``"pi"`` or ``"natural"``.
    :param seed: training seed.
    :param cfg: ``{"model": PiPILCO kwargs, "train": {...}, "eval": {...}}``.
    :param folder: run folder.
    :param log_prefix: prefix of the progress lines printed per episode.
    :param tensorboard: write TensorBoard logs under ``folder/tb``.
    :param context: train and evaluate at this context instead of the env's nominal one
        (for studies of other systems, e.g. the original PILCO's cart-pole).
    :param parallel_restarts: optimise the fresh policy starts in a second process
        (:class:`~pi_pilco.PILCOSettings`); it changes the wall time, not the results, so it
        is not part of the run's config (a run may resume with the other choice). Each
        episode's row records it, and the CPU that ran it (``cpu``: model and torch's kernel
        set); a resume on another kind of CPU says so, since the run then reproduces neither
        machine's whole run.
    """
    from typing import cast

    import gymnasium as gym
    import torch

    import pi_mdp
    from benchmarks.evaluation import pilco_success_at
    from benchmarks.train_checkpoint import (
        load_checkpoint,
        remove_checkpoint,
        run_identity,
        save_checkpoint,
    )
    from pi_pilco import PiPILCO

    record_path = folder / "train.json"
    if record_path.exists():
        return json.loads(record_path.read_text())
    if variant not in ("pi", "natural"):
        raise ValueError(f"PILCO variants are 'pi' and 'natural', got {variant!r}")
    torch.set_num_threads(1)  # stable timings, and two runs side by side on 2 cores
    env = gym.make(env_id) if context is None else gym.make(env_id, context=context)
    if variant == "pi":
        env = pi_mdp.PiMDPWrapper(env)
    tb = str(folder / "tb") if tensorboard else None
    identity = run_identity(env_id, variant, seed, cfg, context)
    # which CPU ran each episode: a run is bit-identical only on one kind of CPU
    this_cpu = cpu_kind()
    resumed = load_checkpoint(folder, identity, env, tensorboard_log=tb)
    if resumed is None:
        settings = dict(cfg["model"])
        model = PiPILCO(
            settings.pop("policy", DEFAULT_PILCO_POLICY),
            env,
            seed=seed,
            tensorboard_log=tb,
            **{**settings, "parallel_restarts": parallel_restarts},
        )
        episodes: list[dict[str, Any]] = []
        train_seconds = test_seconds = 0.0
        commands = [command_line()]
    else:
        model, progress = resumed
        model.parallel_restarts = parallel_restarts
        episodes, train_seconds = progress["episodes"], progress["train_seconds"]
        test_seconds = progress["test_seconds"]
        commands = [*progress["commands"], command_line()]
        print(f"{log_prefix}resumed after episode {len(episodes)} ({train_seconds:.0f} s)")
        before = episodes[-1].get("cpu") if episodes else None
        if before is not None and before != this_cpu:
            print(
                f"{log_prefix}episode {len(episodes)} ran on {before}, this machine is "
                f"{this_cpu}: the run goes on with this CPU's rounding, so it reproduces "
                f"neither machine's whole run"
            )
    transform = cast(pi_mdp.PiMDPWrapper, env).transform if variant == "pi" else None
    nominal = cast(Any, env.unwrapped).get_context()
    ev, tr = cfg["eval"], cfg["train"]
    stop_seed = tr.get("stop_seed", ev["seed"])
    solved_at = None
    if episodes and _solved(episodes[-1], tr["success_target"]):
        solved_at = len(episodes)  # stopped after the last episode, before its files
    episode = len(episodes)
    while solved_at is None and episode < tr["max_episodes"]:
        episode += 1
        start = time.perf_counter()
        model.learn(model.control_steps, reset_num_timesteps=episode == 1, tb_log_name="pilco")
        train_seconds += time.perf_counter() - start
        row: dict[str, Any] = dict(model.history[-1])
        row["parallel_restarts"] = parallel_restarts
        row["cpu"] = this_cpu
        if episode > model.n_random_episodes:
            test_start = time.perf_counter()
            row.update(
                pilco_success_at(
                    model, env_id, nominal, ev["n_episodes"], stop_seed, ev["steps"], transform
                )
            )
            row["test_seconds"] = time.perf_counter() - test_start
            test_seconds += row["test_seconds"]
            # learn() dumped this episode's logs at num_timesteps: dump the test at that step
            model.logger.record("eval/strict_success_c_train", row["success_strict"])
            model.logger.dump(step=model.num_timesteps)
            # "paper": the paper's success test, the last step's velocities alone (it also
            # passes a pendulum hanging still); "strict" also asks for the pole upright
            print(
                f"{log_prefix}episode {episode}: success at c_train strict "
                f"{row['success_strict']:.2f}, paper (velocities only) "
                f"{row['success_paper']:.2f}, return {row['mean_return']:.1f} "
                f"({train_seconds:.0f} s)",
                flush=True,
            )
        row["train_wall_seconds"] = train_seconds
        row["wall_seconds"] = train_seconds + test_seconds
        episodes.append(row)
        if _solved(row, tr["success_target"]):
            solved_at = episode
        progress = {
            "episodes": episodes,
            "train_seconds": train_seconds,
            "test_seconds": test_seconds,
            "commands": commands,
        }
        save_checkpoint(folder, model, identity, progress)
    result = {
        "command": commands[0],
        "machine": machine(),
        "algo": "pilco",
        "env_id": env_id,
        "config": cfg,
        "variant": variant,
        "seed": seed,
        "context": nominal,
        "stop_seed": stop_seed,
        "solved": solved_at is not None,
        "episodes": solved_at or len(episodes),
        "interaction_seconds": model.num_timesteps * ENV_DT[env_id],
        "train_wall_seconds": train_seconds,
        "test_wall_seconds": test_seconds,
        "wall_seconds": train_seconds + test_seconds,
        "final_success_strict": episodes[-1].get("success_strict"),
        "final_success_paper": episodes[-1].get("success_paper"),
        "history": episodes,
    }
    if len(commands) > 1:
        result["resumed_by"] = commands[1:]
    folder.mkdir(parents=True, exist_ok=True)
    model.save(folder / "model.zip")
    write_json_atomic(record_path, result)
    remove_checkpoint(folder)
    return result
