"""DAgger: a decentralized network policy that learns PPC's action from local observations.

The learner is an SB3 ``MlpPolicy`` (so the result is an ordinary PPO ``model.zip``,
judged, resumed or fine-tuned like the others); the expert is PPC acting on the same
observations (:class:`~ppc_marl.policies.PPCPolicy`), so the learner needs nothing the
observation does not carry. Each iteration (Ross, Gordon and Bagnell, 2011)

1. rolls the shared batched env out for ``rollout_steps`` steps, every copy driven by
   the expert with probability ``expert_decay ** iteration`` and by the learner
   otherwise (the learner's mistakes put it in the states it must learn to leave);
2. labels every visited observation with the expert's action and adds it to the
   dataset (the newest ``max_rows`` kept);
3. fits the policy's mean action to the labels: ``gradient_steps`` Adam steps of the
   mean squared error on minibatches of ``batch_size``.

Agent-steps count the rows collected, as SB3 counts them for PPO.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DaggerSettings", "dagger", "TeamExpert"]


@dataclass(frozen=True)
class DaggerSettings:
    """DAgger's hyperparameters (``baselines/configs/dagger.yaml``).

    Parameters
    ----------
    rollout_steps : int
        Steps of the batched env per iteration.
    expert_decay : float
        In [0, 1]: the expert drives a copy with probability ``expert_decay **
        iteration``.
    gradient_steps : int
        Adam steps per iteration.
    batch_size : int
        Rows per minibatch.
    learning_rate, final_learning_rate : float
        The learning rate of the first and of the last iteration (geometric in between).
    max_rows : int
        The dataset keeps about the newest ``max_rows`` rows (whole iterations).
    """

    rollout_steps: int = 500
    expert_decay: float = 0.5
    gradient_steps: int = 2000
    batch_size: int = 1024
    learning_rate: float = 1e-3
    final_learning_rate: float = 1e-4
    max_rows: int = 2_000_000

    @classmethod
    def from_dict(cls, d: dict) -> DaggerSettings:
        """The settings of a config's ``dagger`` mapping, validated.

        Parameters
        ----------
        d : dict
            Field names and values (absent ones keep their defaults).

        Returns
        -------
        DaggerSettings
            The settings.

        Raises
        ------
        ValueError
            If a name is unknown, a count is below 1 or ``expert_decay`` is outside
            [0, 1].
        """
        known = cls.__dataclass_fields__
        bad = sorted(set(d) - set(known))
        if bad:
            raise ValueError(f"dagger hyperparameters: unknown {bad}; valid: {sorted(known)}")
        out = cls(**d)
        for name in ("rollout_steps", "gradient_steps", "batch_size", "max_rows"):
            if int(getattr(out, name)) < 1:
                raise ValueError(f"dagger {name} must be >= 1, got {getattr(out, name)}")
        if not 0.0 <= out.expert_decay <= 1.0:
            raise ValueError(f"dagger expert_decay must be in [0, 1], got {out.expert_decay}")
        return out


class TeamExpert:
    """PPC on the entries of a :class:`~ppc_marl.environments.teams.TeamBatchEnv`.

    One :class:`~ppc_marl.policies.PPCPolicy` per copy, built on the env running the
    copy's current team (its parameters and memory are per team). ``predict`` as SB3's.

    Parameters
    ----------
    venv : TeamBatchEnv
        The env whose entries the expert acts on.
    """

    def __init__(self, venv):
        self.venv = venv
        self._policies: dict[int, tuple] = {}

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style: PPC's action on every entry, copy by copy.

        Parameters
        ----------
        obs : (num_envs, size) array
            The env's observations; rows ``offsets[c]:offsets[c + 1]`` are copy ``c``'s.
        state, episode_start, deterministic
            Ignored (SB3's signature).

        Returns
        -------
        actions : (num_envs, 6) float32 array
            PPC's normalized actions.
        state : None
            No recurrent state.
        """
        from ..policies import PPCPolicy

        out = np.empty((obs.shape[0], 6), np.float32)
        v = self.venv
        for c in range(v.n_copies):
            env, _ = v.env_of(c)
            held = self._policies.get(c)
            if held is None or held[0] is not env:  # a new team: a new expert
                held = (env, PPCPolicy(env))
                self._policies[c] = held
            rows = slice(v.offsets[c], v.offsets[c + 1])
            out[rows] = held[1].predict(obs[rows])[0]
        return out, None


def _mean_action(policy, obs):
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def dagger(model, venv, total_timesteps: int, settings: DaggerSettings, on_iteration=None):
    """Train ``model.policy`` (an SB3 PPO model on ``venv``) by DAgger for ``total_timesteps``.

    Parameters
    ----------
    model : stable_baselines3.PPO
        Its ``num_timesteps`` advances by the rows collected.
    venv : SharedPolicyVecEnv
        The shared batched env (autoreset on).
    total_timesteps : int
        Agent-steps to collect (rows of the dataset, before the ``max_rows`` cap).
    settings : DaggerSettings
        The hyperparameters.
    on_iteration : callable, optional
        ``on_iteration(model)`` after every fit (learning curves, progress).

    Returns
    -------
    stable_baselines3.PPO
        ``model``, trained; ``num_timesteps`` advanced by the rows collected
        (whole iterations: at least ``total_timesteps``).
    """
    import torch
    from stable_baselines3.common.logger import configure

    from ..policies import PPCPolicy

    if getattr(model, "_logger", None) is None:  # learn() would have made one
        model.set_logger(configure(None, []))

    base = venv.unwrapped
    sizes = getattr(base, "sizes", None)  # a TeamBatchEnv: copies of different sizes
    expert = TeamExpert(base) if sizes is not None else PPCPolicy(base)
    if sizes is None:
        sizes = np.full(base.n_copies, base.n_agents)
    policy = model.policy
    params = [
        *policy.pi_features_extractor.parameters(),
        *policy.mlp_extractor.policy_net.parameters(),
        *policy.action_net.parameters(),
    ]
    opt = torch.optim.Adam(params, lr=settings.learning_rate)
    b = base.n_copies
    rng = np.random.default_rng(model.seed)
    obs = venv.reset()
    rows_x, rows_y, kept = [], [], 0
    start = model.num_timesteps
    per_iter = settings.rollout_steps * venv.num_envs
    iterations = max(1, -(-int(total_timesteps) // per_iter))  # ceil
    for it in range(iterations):
        p_expert = settings.expert_decay**it
        by_expert = np.repeat(rng.random(b) < p_expert, sizes)[:, None]
        xs, ys = [], []
        for _ in range(settings.rollout_steps):
            a_exp = expert.predict(obs)[0]
            if by_expert.all():
                act = a_exp
            else:
                with torch.no_grad():
                    learner = _mean_action(policy, torch.as_tensor(obs)).numpy()
                act = np.where(by_expert, a_exp, np.clip(learner, -1.0, 1.0))
            xs.append(obs.copy())
            ys.append(np.clip(a_exp, -1.0, 1.0))
            obs, _, _, _ = venv.step(act.astype(np.float32))
        rows_x.append(np.concatenate(xs).astype(np.float32))
        rows_y.append(np.concatenate(ys).astype(np.float32))
        kept += rows_x[-1].shape[0]
        while kept - rows_x[0].shape[0] >= settings.max_rows:
            kept -= rows_x.pop(0).shape[0]
            rows_y.pop(0)
        model.num_timesteps = start + (it + 1) * per_iter
        x = torch.as_tensor(np.concatenate(rows_x))
        y = torch.as_tensor(np.concatenate(rows_y))
        # learning rate falls geometrically over the iterations, to the final one
        frac = it / max(iterations - 1, 1)
        lr0, lr1 = settings.learning_rate, settings.final_learning_rate
        lr = lr0 * (lr1 / lr0) ** frac
        for group in opt.param_groups:
            group["lr"] = lr
        policy.set_training_mode(True)
        for _ in range(settings.gradient_steps):
            idx = torch.randint(0, x.shape[0], (settings.batch_size,))
            loss = torch.mean((_mean_action(policy, x[idx]) - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        policy.set_training_mode(False)
        model.logger.record("dagger/loss", loss.item())
        model.logger.record("dagger/p_expert", p_expert)
        if on_iteration is not None:
            on_iteration(model)
    return model
