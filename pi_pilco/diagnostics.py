"""Per-iteration logging of PiPILCO through SB3's logger (stdout, CSV, TensorBoard)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

if TYPE_CHECKING:
    from pi_pilco.gp import GPDynamicsModel
    from pi_pilco.pilco import PiPILCO

__all__ = ["heldout_errors", "log_iteration", "prediction_figure", "state_names"]


def heldout_errors(
    dynamics: GPDynamicsModel, inputs: np.ndarray, targets: np.ndarray
) -> dict[str, float]:
    """One-step prediction errors of the fitted GP on transitions it was not fitted on (a new
    episode's, before they join the data), per output ``a``.

    Computed without gradients from the posterior the policy objective used; nothing is
    refitted, so training is unchanged.

    :param dynamics: the fitted GP.
    :param inputs: ``(n, D + F)`` observation-action pairs.
    :param targets: ``(n, E)`` the observed state increments, in model units.
    :return: ``heldout_rmse_out{a}`` (root mean squared error of the posterior mean, in model
        units) and ``heldout_nll_out{a}`` (mean negative log predictive density per point,
        with the noise variance), for each output.
    """
    with torch.no_grad():
        mean, var = dynamics.predict(inputs, include_noise=True)  # (E, n)
        y = torch.as_tensor(targets, dtype=mean.dtype).T
        err2 = (y - mean) ** 2
        var = var.clamp_min(1e-300)
        rmse = err2.mean(1).sqrt()
        nll = (0.5 * (torch.log(2 * torch.pi * var) + err2 / var)).mean(1)
    out: dict[str, float] = {}
    for a in range(len(rmse)):
        out[f"heldout_rmse_out{a}"] = float(rmse[a])
        out[f"heldout_nll_out{a}"] = float(nll[a])
    return out


def state_names(model: PiPILCO) -> tuple[list[str], str]:
    """Labels of the model state's entries and the name of their units.

    The observation names are the env's declared ones (its Π units when wrapped in
    :class:`~pi_mdp.PiMDPWrapper`, else ``metadata["units"]`` of the unwrapped env), ``obs[i]``
    when it declares none that fit; with ``angle_observations`` a cosine-sine pair is one
    angle (``cos_theta`` → ``theta``).

    :return: one label per state entry (natural ones with their unit in brackets) and
        ``"Π units"`` or ``"natural units"``.
    """
    obs_dim = model.policy.obs_dim
    units: Any = None
    if model.pi_units is not None:
        units = model.pi_units
    elif model.env is not None:
        units = getattr(model.env.get_attr("unwrapped")[0], "metadata", {}).get("units")
    observation = units.get("observation") if isinstance(units, dict) else None
    if isinstance(observation, dict) and len(observation) == obs_dim:
        pi = model.pi_units is not None
        names = [f"{k} (Π)" if pi else f"{k} [{u}]" for k, u in observation.items()]
        raw = list(observation)
    else:
        names = raw = [f"obs[{i}]" for i in range(obs_dim)]
    kind = "natural units" if model.pi_units is None else "Π units"
    layout = model.angle_layout
    if layout is None:
        return names, kind
    cosines = {c: s for c, s in layout.pairs}
    labels = []
    for j in layout.state_from_obs:
        if j in cosines:
            cos, sin = raw[j], raw[cosines[j]]
            angle = cos[4:] if cos.startswith("cos_") else f"angle of ({cos}, {sin})"
            labels.append(f"{angle} [rad]")  # an angle is the same in both units
        else:
            labels.append(names[j])
    return labels, kind


def prediction_figure(
    means: torch.Tensor,
    covs: torch.Tensor,
    real: np.ndarray,
    names: list[str],
    title: str | None = None,
) -> Any:
    """Predicted state distribution (mean ± 2 std) against the real trajectory, per dimension.

    :param means: predicted means ``(H+1, D)``.
    :param covs: predicted covariances ``(H+1, D, D)``.
    :param real: observed trajectory ``(T, D)`` in the same units.
    :param names: one label per dimension.
    :param title: title of the figure (e.g. the units), or None.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = means.detach().numpy()
    sd = np.sqrt(np.clip(np.diagonal(covs.detach().numpy(), axis1=1, axis2=2), 0, None))
    dims = m.shape[1]
    fig, axes = plt.subplots(1, dims, figsize=(3.2 * dims, 2.6), squeeze=False)
    t = np.arange(len(m))
    for d, ax in enumerate(axes[0]):
        ax.fill_between(t, m[:, d] - 2 * sd[:, d], m[:, d] + 2 * sd[:, d], alpha=0.3, label="±2σ")
        ax.plot(t, m[:, d], label="predicted")
        ax.plot(np.arange(len(real)), real[:, d], "k.", ms=3, label="real")
        ax.set_title(names[d], fontsize=9)
        ax.set_xlabel("model step")
    axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _loss_figure(losses: list[float]) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 2.6))
    ax.plot(losses)
    ax.set_xlabel("objective evaluation")
    ax.set_ylabel("predicted cost")
    fig.tight_layout()
    return fig


def log_iteration(
    model: PiPILCO, iteration: int, stats: dict[str, float], info: dict[str, Any]
) -> dict[str, float]:
    """Record one PILCO iteration; returns the scalars (also kept in ``model.history``)."""
    from stable_baselines3.common.logger import Figure, TensorBoardOutputFormat

    logger = model.logger
    # figures cost ~50 ms each and only TensorBoard shows them
    plots = any(isinstance(f, TensorBoardOutputFormat) for f in logger.output_formats)
    record: dict[str, float] = {
        "iteration": float(iteration),
        "episodes": float(model.n_episodes),
        "timesteps": float(model.num_timesteps),
        "real_return": stats["model_step_return"],
        "real_return_model_cost": stats["model_cost_return"],
        "env_return": stats["env_return"],
        "n_data": float(len(model.inputs)),
    }
    logger.record("pilco/iteration", iteration)
    logger.record("pilco/episodes", model.n_episodes)
    logger.record("pilco/n_data", len(model.inputs))
    logger.record("pilco/real_return", stats["model_step_return"])
    logger.record("pilco/real_return_model_cost", stats["model_cost_return"])
    logger.record("rollout/episode_return", stats["env_return"])
    a = 0
    while f"heldout_rmse_out{a}" in stats:
        for kind in ("rmse", "nll"):
            value = stats[f"heldout_{kind}_out{a}"]
            logger.record(f"gp/out{a}/heldout_{kind}", value)
            record[f"heldout_{kind}_out{a}"] = value
        a += 1
    if "gp" in info:
        report = info["gp"]
        for a in range(report.lengthscales.shape[0]):
            for d in range(report.lengthscales.shape[1]):
                logger.record(f"gp/out{a}/lengthscale{d}", float(report.lengthscales[a, d]))
            logger.record(f"gp/out{a}/signal_variance", float(report.signal_variance[a]))
            logger.record(f"gp/out{a}/noise_variance", float(report.noise_variance[a]))
            logger.record(f"gp/out{a}/mll_per_point", float(report.mll_per_point[a]))
        logger.record("gp/fit_seconds", report.seconds)
        logger.record("gp/sparse", int(report.sparse))
        record["gp_seconds"] = report.seconds
    if "lengthscales_reset" in info:
        logger.record("pilco/lengthscales_reset", info["lengthscales_reset"])
        record["lengthscales_reset"] = float(info["lengthscales_reset"])
    if "opt" in info:
        opt = info["opt"]
        predicted_return = model.settings.horizon - opt["best_loss"]
        logger.record("pilco/predicted_return", predicted_return)
        logger.record("pilco/policy_loss", opt["best_loss"])
        logger.record("pilco/policy_evaluations", len(opt["losses"]))
        logger.record("pilco/nonfinite_objective", opt["nonfinite"])
        logger.record("time/policy_opt_seconds", opt["seconds"])
        if opt["losses"] and plots:
            logger.record(
                "pilco/policy_loss_curve",
                Figure(_loss_figure(opt["losses"]), close=True),
                exclude=("stdout", "log", "json", "csv"),
            )
        record["predicted_return"] = predicted_return
        record["policy_seconds"] = opt["seconds"]
        if "restart_losses" in opt:
            # 1 when a fresh random initialisation beat the warm-started policy
            warm, *fresh = opt["restart_losses"]
            won = float(min(fresh) < warm)
            logger.record("pilco/restart_won", won)
            logger.record("pilco/warm_start_predicted_return", model.settings.horizon - warm)
            record["restart_won"] = won
    if "prediction" in info:
        # predicted_return covers the horizon; this covers the real episode's model steps,
        # the same steps as real_return and real_return_model_cost (the prediction runs over
        # max(horizon, episode model steps); an episode cut short counts its steps only)
        costs = info["prediction"][2]
        steps = min(len(costs), len(model._last_trajectory) - 1)
        episode_return = float(steps - costs[:steps].sum())
        logger.record("pilco/predicted_episode_return", episode_return)
        record["predicted_episode_return"] = episode_return
    if "prediction" in info and plots:
        means, covs, _ = info["prediction"]
        names, kind = state_names(model)
        title = f"predicted (mean ± 2σ) and real model state, in {kind}"
        figure = prediction_figure(means, covs, model._last_trajectory, names, title)
        logger.record(
            "pilco/predicted_state",
            Figure(figure, close=True),
            exclude=("stdout", "log", "json", "csv"),
        )
    return record
