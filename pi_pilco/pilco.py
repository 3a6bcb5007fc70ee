"""``PiPILCO``: PILCO on Stable-Baselines3's ``BaseAlgorithm`` API.

On a :class:`~pi_mdp.PiMDPWrapper` env the GP dynamics and the policy live in Π units and the
cost is evaluated in natural units through Φ_Π⁻¹ (Π-PILCO); on a natural env it is plain PILCO
(Deisenroth & Rasmussen, 2011), the paper's baseline.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, TypeVar, cast

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv

from pi_pilco.angles import AngleLayout, initial_state, model_states
from pi_pilco.diagnostics import heldout_errors, log_iteration
from pi_pilco.env_interface import (
    EnvCost,
    check_angle_scale,
    check_attachable,
    check_spaces,
    env_cost,
    pi_units_of,
)
from pi_pilco.gp import GPDynamicsModel
from pi_pilco.moments import gp_moment_match, rollout
from pi_pilco.moments.gp0_compiled import kernel as gp0_kernel
from pi_pilco.moments.gp0_compiled import moments_backend
from pi_pilco.optimisation import max_evaluations, minimise_lbfgs, minimise_with_restarts
from pi_pilco.particles import ParticleNoise, particle_rollout
from pi_pilco.policies import LinearPolicy, PILCOPolicy, RBFLinearPolicy, RBFPolicy, make_policy
from pi_pilco.progress import Progress, progress_bars
from pi_pilco.rollouts import Actor, random_actor, run_episode, sample_resets
from pi_pilco.settings import PILCOSettings, SettingsAttributes
from pi_pilco.threads import torch_threads

__all__ = ["PiPILCO"]

DTYPE = torch.float64
SelfPiPILCO = TypeVar("SelfPiPILCO", bound="PiPILCO")


class PiPILCO(SettingsAttributes, BaseAlgorithm):
    """PILCO: probabilistic inference for learning control, with GPyTorch dynamics.

    The loop of ``learn``: ``n_random_episodes`` episodes with random actions, then per
    iteration: fit the GP on all data, optimise the policy on the predicted return over
    ``horizon`` model steps with analytic moment matching (or particles:
    ``propagation="particles"``), run one real episode with the policy
    and add it to the data. ``total_timesteps`` counts real env steps.

    The algorithm settings (``horizon`` to ``n_threads`` below) are the fields of
    :class:`~pi_pilco.PILCOSettings`, where each is documented; the model keeps them as
    :attr:`settings` and reads and writes each as an attribute (``model.horizon``).

    :param policy: ``"RBFPolicy"``, ``"LinearPolicy"``, ``"RBFLinearPolicy"`` or a
        :class:`PILCOPolicy` subclass.
    :param env: the env (natural, or wrapped in :class:`~pi_mdp.PiMDPWrapper` for Π-PILCO), its
        id, or a VecEnv holding one env.
    :param policy_kwargs: keyword arguments of the policy (e.g. ``n_basis``).
    :param tensorboard_log: TensorBoard log folder, or None.
    :param verbose: 0 silent, 1 one table per iteration and a progress line every 10 s of a
        policy optimisation, 2 debug.
    :param seed: seed of numpy, torch, the env and the policy initialisation.
    :param device: only ``"cpu"`` (GP linear algebra in float64).
    :raises ValueError: for a bad setting, naming it and its value.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "RBFPolicy": RBFPolicy,
        "LinearPolicy": LinearPolicy,
        "RBFLinearPolicy": RBFLinearPolicy,
    }
    policy: PILCOPolicy

    def __init__(
        self,
        policy: str | type[PILCOPolicy],
        env: GymEnv | str | None,
        horizon: int = 40,
        action_repeat: int = 1,
        episode_steps: int | None = None,
        n_random_episodes: int = 1,
        random_action_hold: int = 1,
        policy_iterations: int = 100,
        gp_iterations: int = 100,
        sparse_threshold: int = 1000,
        num_inducing: int = 300,
        cost_target: Any | None = None,
        cost_weight: Any | None = None,
        cost_exploration: float = 0.0,
        initial_state_samples: int = 200,
        checkpoint: bool = False,
        angle_observations: Sequence[Sequence[int]] | None = None,
        policy_restarts: int = 0,
        restart_screen_iterations: int | None = None,
        lengthscale_reset: float | None = None,
        parallel_restarts: bool = False,
        propagation: str = "moments",
        n_particles: int = 100,
        moments_backend: str = "torch",
        n_threads: int | None = 1,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        # the keyword arguments that are settings, validated (naming the field and value)
        settings = PILCOSettings.from_dict(locals())
        if str(device) != "cpu":
            raise ValueError(f"PiPILCO runs on the CPU in float64, got device={device!r}")
        if isinstance(env, str):
            env = gym.make(env)
        if env is not None:
            check_spaces(env.observation_space, env.action_space)
        elif _init_setup_model:
            raise ValueError("PiPILCO needs an env (or its id); env=None is only for load()")
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=1.0,  # L-BFGS step; the line search scales it
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
            supported_action_spaces=(gym.spaces.Box,),
        )
        #: the algorithm settings (also read and written as attributes: ``model.horizon``)
        self.settings = settings
        self.angle_layout: AngleLayout | None = None
        # training data at the model's control interval, in model units
        self.inputs = np.zeros((0, 0))
        self.targets = np.zeros((0, 0))
        self.n_episodes = 0
        self.init_mean: torch.Tensor | None = None
        self.init_cov: torch.Tensor | None = None
        self.cost: EnvCost | None = None
        self.history: list[dict[str, float]] = []
        self._policy_initialised = False
        #: Π units of the env the model is for (None: a natural env); kept through save/load
        self.pi_units: dict[str, Any] | None = None if env is None else pi_units_of(env)
        #: context of the env in the last :meth:`learn` (Π envs), None before or for natural envs
        self.training_context: dict[str, float] | None = None
        # progress reports of the learn in progress (None outside learn)
        self._progress: Progress | None = None
        #: seed of the particles' base noise of the last policy optimisation (particles only)
        self.particle_seed: int | None = None
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup

    @property
    def control_steps(self) -> int:
        """Env steps of one real training episode."""
        return self.settings.episode_steps or self.settings.horizon * self.settings.action_repeat

    def _setup_model(self) -> None:
        self.set_random_seed(self.seed)
        assert self.observation_space is not None and self.action_space is not None
        check_spaces(self.observation_space, self.action_space)
        policy_class = cast(type[PILCOPolicy], self.policy_class)
        obs_box = cast(gym.spaces.Box, self.observation_space)
        act_box = cast(gym.spaces.Box, self.action_space)
        self.policy = make_policy(policy_class, obs_box, act_box, self.policy_kwargs)
        obs_dim = self.policy.obs_dim
        act_dim = self.policy.action_dim
        self.angle_layout = (
            None
            if self.settings.angle_observations is None
            else AngleLayout.make(obs_dim, self.settings.angle_observations)
        )
        state_dim = self.state_dim
        # unseeded: fresh entropy, as SB3 does (seed 0 for everyone would be a hidden seed)
        seed = self.seed
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(1))
        self.dynamics = GPDynamicsModel(
            obs_dim + act_dim,
            state_dim,
            sparse_threshold=self.settings.sparse_threshold,
            num_inducing=self.settings.num_inducing,
            seed=seed,
        )
        self.inputs = np.zeros((0, obs_dim + act_dim))
        self.targets = np.zeros((0, state_dim))
        self._np_rng = np.random.default_rng(seed)
        self._torch_gen = torch.Generator().manual_seed(seed)
        if self.env is not None:
            self._set_cost()

    @property
    def state_dim(self) -> int:
        """Entries of the model state: the observation's, less one per angle pair."""
        if self.angle_layout is None:
            return self.policy.obs_dim
        return self.angle_layout.state_dim

    def _set_cost(self) -> None:
        assert self.env is not None
        self.cost = env_cost(
            self.env, self.policy.obs_dim, self.settings.cost_target, self.settings.cost_weight
        )
        if self.angle_layout is not None:
            check_angle_scale(self.cost, self.angle_layout.pairs)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Attach a new env; its cost and Π transform are re-read, and again at the start of
        each :meth:`learn` (after the env's reset, which re-reads its context).

        A natural model needs an env with the same spaces. A Π model needs an env with the
        same Π units and space shapes, at any context: a :class:`~pi_mdp.PiMDPWrapper`'s
        boxes depend on the context it was built at, and the model keeps its own (the Π
        action limit it was trained with; the wrapper clips to the actuator in newtons).

        :raises ValueError: for an env with other Π units or other space shapes.
        """
        assert self.observation_space is not None and self.action_space is not None
        own_spaces = self.observation_space, self.action_space
        if check_attachable(env, self.pi_units, own_spaces) is None:
            super().set_env(env, force_reset=force_reset)
        else:  # SB3 checks the spaces for equality: show it the env's own for the while
            self.observation_space, self.action_space = env.observation_space, env.action_space
            try:
                super().set_env(env, force_reset=force_reset)
            finally:
                self.observation_space, self.action_space = own_spaces
        self._set_cost()

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed numpy, torch, the env and the action space (SB3 semantics)."""
        if seed is None:
            return
        set_random_seed(seed, using_cuda=False)
        self.action_space.seed(seed)
        if self.env is not None:
            self.env.seed(seed)

    # ------------------------------------------------------------------ data collection

    def _estimate_initial_state(self, env: VecEnv) -> None:
        samples = sample_resets(env, self.settings.initial_state_samples)
        self.init_mean, self.init_cov = initial_state(samples, self.angle_layout)

    def _run_episode(self, callback: BaseCallback, act: Actor) -> tuple[dict[str, float], bool]:
        """One real episode; adds its transitions to the data. Returns stats, keep-going flag."""
        episode = run_episode(self, callback, act, self.settings.action_repeat, self.control_steps)
        states = model_states(episode.observations, self.angle_layout, self.init_mean)
        stats = {
            "env_return": episode.env_return,
            "model_step_return": episode.model_step_return,
            "model_cost_return": self._model_cost_return(episode.observations),
            "env_steps": float(episode.env_steps),
        }
        if len(episode.actions):
            pairs = np.hstack([episode.observations[:-1], episode.actions])
            deltas = states[1:] - states[:-1]
            if self.dynamics.is_fitted:
                # held out: the GP was fitted before this episode's transitions joined the data
                stats.update(heldout_errors(self.dynamics, pairs, deltas))
            self.inputs = np.concatenate([self.inputs, pairs])
            self.targets = np.concatenate([self.targets, deltas])
        self.n_episodes += 1
        self._last_trajectory = states
        return stats, episode.keep_going

    def _model_cost_return(self, observations: np.ndarray) -> float:
        """The real episode's return under the model's own cost: ``Σ 1 - c(o_t)`` over the
        observations after each model step (natural units through the same :class:`EnvCost`
        as the predicted return), so that it compares with the predicted episode return
        whatever the env's reward is."""
        assert self.cost is not None
        obs = torch.as_tensor(observations[1:], dtype=DTYPE)
        zero = torch.zeros(obs.shape[1], obs.shape[1], dtype=DTYPE)
        with torch.no_grad():
            costs = [float(self.cost.expected_cost(o, zero)) for o in obs]
        return float(len(costs) - sum(costs))

    def _random_actor(self) -> Actor:
        """Uniformly random actions for one episode, each held ``random_action_hold`` steps."""
        space = cast(gym.spaces.Box, self.action_space)
        return random_actor(space, self.settings.random_action_hold, self._np_rng)

    def _policy_action(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.policy(torch.as_tensor(obs, dtype=DTYPE)).numpy()

    # ------------------------------------------------------------------ model and policy

    def predict_trajectory(
        self, horizon: int | None = None, exploration: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Moment-matched prediction from the initial state distribution (model units).

        With ``angle_observations`` the means and covariances are of the model state (θ in
        place of each cosine-sine pair), see :mod:`pi_pilco.angles`.

        :param horizon: model steps (default: the training horizon).
        :param exploration: costs of the policy objective, ``E[c] + b·std[c]`` with ``b =
            cost_exploration``, instead of the expected costs.
        :return: means ``(H+1, D)``, covariances ``(H+1, D, D)``, expected costs ``(H,)``.
        """
        # inside learn the count is already set and this is a no-op
        with torch_threads(self.settings.n_threads):
            return self._predict_trajectory(horizon, exploration)

    def _predict_trajectory(
        self, horizon: int | None, exploration: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self.init_mean is None or self.init_cov is None or self.cost is None:
            raise RuntimeError("call learn() first: the model has no data or no env")
        horizon = horizon or self.settings.horizon
        b = self.settings.cost_exploration if exploration else 0.0
        if self.settings.propagation == "particles":
            return self._particle_trajectory(horizon, b)
        dynamics = partial(gp_moment_match, self.dynamics.moment_params())
        cost: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] = self.cost.expected_cost
        if b != 0.0:
            cost = partial(self.cost.exploring_cost, b=b)
        with moments_backend(self.settings.moments_backend):
            means, covs, costs = rollout(
                self.init_mean,
                self.init_cov,
                self.policy.moment_match,
                dynamics,
                horizon,
                cost,
                self.settings.checkpoint,
                self.angle_layout,
            )
        assert costs is not None
        return means, covs, costs

    def _particle_trajectory(
        self, horizon: int, b: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The particles' means, covariances and mean costs (+ ``b`` times their std)."""
        assert self.init_mean is not None and self.init_cov is not None and self.cost is not None
        seed = self.particle_seed if self.particle_seed is not None else (self.seed or 0)
        noise = ParticleNoise(seed, self.settings.n_particles, self.state_dim)
        states, costs = particle_rollout(
            self.init_mean,
            self.init_cov,
            self.policy,
            self.dynamics.moment_params(),
            horizon,
            noise,
            self.cost.pointwise_cost,
            self.angle_layout,
        )
        assert costs is not None
        centred = states - states.mean(1, keepdim=True)
        covs = centred.mT @ centred / (states.shape[1] - 1)
        expected = costs.mean(1)
        if b != 0.0:
            expected = expected + b * costs.std(1).clamp_min(1e-12)
        return states.mean(1), covs, expected

    def _policy_input_spread(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and spread (std) of the policy's inputs in the data; the spread is floored at
        1 % of the largest, so that an input that barely varies gets no tiny scale."""
        states = torch.as_tensor(self.inputs[:, : self.policy.obs_dim], dtype=DTYPE)
        std = states.std(0)
        return states.mean(0), std.clamp_min(1e-2 * float(std.max()) + 1e-12)

    def _initialise_policy(self) -> None:
        # relative to the data's spread, so that natural and Π units start alike
        mean, spread = self._policy_input_spread()
        self.policy.initialise(mean, spread, self._torch_gen)
        self._policy_initialised = True

    def _reset_blind_lengthscales(self) -> int:
        """Set the policy lengthscales longer than ``lengthscale_reset`` times their input's
        spread in the data back to that spread; return how many were reset."""
        log_ell = getattr(self.policy, "log_lengthscales", None)
        if log_ell is None:  # a policy without lengthscales (linear)
            return 0
        factor = self.settings.lengthscale_reset
        assert factor is not None
        spread = self._policy_input_spread()[1].expand_as(log_ell)
        with torch.no_grad():
            blind = log_ell.exp() > factor * spread
            log_ell.copy_(torch.where(blind, spread.log(), log_ell))
        return int(blind.sum())

    def _optimise_policy(self) -> dict[str, Any]:
        """Optimise from the current policy, then from ``policy_restarts`` fresh random
        initialisations (drawn around all data so far); keep the best predicted return."""
        if self.settings.propagation == "particles":
            # fresh base noise for this optimisation, fixed during it (a deterministic objective)
            self.particle_seed = int(torch.randint(0, 2**62, (1,), generator=self._torch_gen))
        params = list(self.policy.parameters())
        restarts, screen = self.settings.policy_restarts, self.settings.restart_screen_iterations
        labels = [f"policy {k}/{restarts + 1}" for k in range(1, restarts + 2)]
        if screen is not None and restarts:
            labels = [labels[0], *(f"{x} (screening)" for x in labels[1:]), "best fresh policy"]
        parallel = self.settings.parallel_restarts and restarts > 0
        if parallel:
            labels[0] += " (fresh starts in a second process)"
        runs = iter(labels)

        def minimise(iterations: int) -> dict[str, Any]:
            result = self._lbfgs_policy(next(runs), iterations)
            if parallel and self._progress is not None:
                self._progress.show("waiting for the fresh policies in the second process")
            return result

        def forked_minimise(iterations: int) -> dict[str, Any]:
            # the child reports nothing: the parent's bars and logs are not its to write
            return self._lbfgs_policy(None, iterations)

        return minimise_with_restarts(
            minimise,
            params,
            self._initialise_policy,
            restarts,
            self.settings.policy_iterations,
            screen if restarts else None,
            forked_minimise if parallel else None,
        )

    def _lbfgs_policy(
        self, label: str | None = "policy", iterations: int | None = None
    ) -> dict[str, Any]:
        """L-BFGS on the predicted return; a NaN/inf objective restores the best parameters.

        :param label: name of this optimisation in the progress reports; None: a silent one
            (no progress, no log lines; the non-finite count is in the result).
        :param iterations: L-BFGS iterations (None: ``policy_iterations``).
        """
        progress = self._progress if label is not None else None
        if iterations is None:
            iterations = self.settings.policy_iterations
        if progress is not None and label is not None:
            progress.start_optimisation(label, max_evaluations(iterations))
        return minimise_lbfgs(
            lambda: self.predict_trajectory(exploration=True)[2].sum(),
            list(self.policy.parameters()),
            iterations,
            on_nonfinite=None
            if label is None
            else lambda why: self.logger.log(
                f"PiPILCO: non-finite policy objective ({why}); kept the best"
            ),
            on_evaluation=None if progress is None else progress.evaluation,
        )

    # ------------------------------------------------------------------ learn

    def learn(
        self: SelfPiPILCO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PiPILCO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPiPILCO:
        """Run the PILCO loop until ``total_timesteps`` real env steps.

        :param total_timesteps: real env steps to collect (random episodes included).
        :param callback: SB3 callback(s); ``on_step`` runs after every real env step.
        :param log_interval: dump the logs every ``log_interval`` PILCO iterations.
        :param tb_log_name: name of the TensorBoard run.
        :param reset_num_timesteps: start the step count (and run folder) anew.
        :param progress_bar: show a progress bar over env steps (tqdm + rich); its
            description shows the GP fit and the policy optimisation's evaluations and
            predicted return (so does any ``ProgressBarCallback`` in ``callback``).
        :return: the trained model.

        Torch runs with ``n_threads`` threads during the call; the caller's count is restored
        afterwards, also when training raises.

        :raises RuntimeError: with ``moments_backend="cpp"`` where its kernel cannot be built
            (before any episode runs).
        """
        if self.settings.moments_backend == "cpp":
            gp0_kernel()  # build it now, or fail with the reason before any work is done
        with torch_threads(self.settings.n_threads):
            try:
                return self._learn(
                    total_timesteps,
                    callback,
                    log_interval,
                    tb_log_name,
                    reset_num_timesteps,
                    progress_bar,
                )
            finally:
                self._progress = None  # the bars close with the training

    def _learn(
        self: SelfPiPILCO,
        total_timesteps: int,
        callback: MaybeCallback,
        log_interval: int,
        tb_log_name: str,
        reset_num_timesteps: bool,
        progress_bar: bool,
    ) -> SelfPiPILCO:
        """The loop of :meth:`learn`, at the thread count it set."""
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        # the progress bar's description shows the GP fit and the policy optimisation
        progress = Progress(
            progress_bars(callback), self.logger, self.verbose, self.settings.horizon
        )
        self._progress = progress
        assert self.env is not None
        # the env was reset: its context (and so Φ_Π⁻¹ for the cost) is the training context
        self._set_cost()
        assert self.cost is not None
        self.training_context = self.cost.context
        if self.init_mean is None:
            self._estimate_initial_state(self.env)
        keep_going = True
        while keep_going and self.num_timesteps < total_timesteps:
            callback.on_rollout_start()
            info: dict[str, Any] = {}
            if self.n_episodes < self.settings.n_random_episodes:
                stats, keep_going = self._run_episode(callback, self._random_actor())
            else:
                episode = self.n_episodes + 1
                progress.show(f"episode {episode}: fitting the GP on {len(self.inputs)} points")
                info["gp"] = self.dynamics.fit(
                    self.inputs, self.targets, iterations=self.settings.gp_iterations
                )
                if not self._policy_initialised:
                    self._initialise_policy()
                elif self.settings.lengthscale_reset is not None:
                    info["lengthscales_reset"] = self._reset_blind_lengthscales()
                info["opt"] = self._optimise_policy()
                with torch.no_grad():
                    # for the logs: over the horizon and at least the real episode's model
                    # steps (the steps of real_return); the objective keeps the horizon
                    steps = self.control_steps // self.settings.action_repeat
                    info["prediction"] = self.predict_trajectory(max(self.settings.horizon, steps))
                predicted = self.settings.horizon - info["opt"]["best_loss"]
                progress.show(f"episode {episode}: predicted return {predicted:.2f}, running")
                stats, keep_going = self._run_episode(callback, self._policy_action)
            callback.on_rollout_end()
            record = log_iteration(self, self.n_episodes, stats, info)
            self.history.append(record)
            if log_interval and self.n_episodes % log_interval == 0:
                self.logger.dump(step=self.num_timesteps)
        callback.on_training_end()
        return self

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Action of the (deterministic) policy; same contract as SB3's ``predict``."""
        return self.policy.predict(observation, state, episode_start, deterministic)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy"], []

    # ------------------------------------------------------------------ save / load

    def save(  # type: ignore[override]
        self,
        path: str | Path,
        exclude: Any = None,
        include: Any = None,
    ) -> None:
        """Write settings (JSON) and tensors (safetensors) to a zip; nothing is pickled."""
        from pi_pilco.serialization import save_model

        save_model(self, path)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfPiPILCO],
        path: str | Path,
        env: GymEnv | None = None,
        device: str = "cpu",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfPiPILCO:
        """Load a model saved by :meth:`save` without unpickling anything.

        :param path: the zip file.
        :param env: env to attach; refused if its units or spaces differ from the saved ones
            (for a Π model: its Π units or space shapes; the context may differ).
        :param custom_objects: ``{"policy_class": cls}`` to load a custom policy class.
        :param kwargs: settings to override (e.g. ``policy_iterations``).
        """
        from pi_pilco.serialization import load_model

        return load_model(cls, path, env=env, custom_objects=custom_objects, **kwargs)
