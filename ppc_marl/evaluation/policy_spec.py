"""What the judge accepts as a policy, turned into one calling convention.

:func:`resolve_policy` takes any of

* a registered controller's name (``"ppc"``, ``"gradient"``, ``"zero"``) or ``"random"``;
* a callable on the ParallelEnv's observation dict returning an action dict
  (``{"agent_0": obs, ...} -> {"agent_0": action, ...}``);
* a callable on the batched observation rows ``(copies * N, obs_size) -> (copies * N, 6)``
  (row ``b * N + i`` is agent ``i`` of copy ``b``), declared with ``batched=True`` or by a
  true ``batched`` attribute on the callable;
* an object with ``predict(obs, deterministic=True)`` (SB3 style, batched rows; an
  ``observation_space`` of shape ``(N * obs_size,)`` means a joint policy on one row per
  copy), an SB3 model among them; ppc_marl's own policies are used this way;
* an object with ``act(obs_dict)`` (dict form);
* a path to an SB3 ``.zip`` or to a run folder holding ``model.zip`` (and ``config.yaml``,
  as ``ppc-marl train`` writes: ``algo`` one of :data:`SB3_ALGOS`), or to an
  RLlib checkpoint folder (``baselines/rllib_ppo.py``; the ``rllib`` extra), or to a
  folder holding ``actor.npz`` (a BenchMARL actor exported by
  ``baselines/benchmarl_mappo.py --export``; judged with numpy alone; one trained with
  fewer neighbour slots than the judged env has reads its first slots,
  :func:`narrowed_to`);
* ``"module:function"`` or ``"path/to/file.py:function"``: the function (or class) is
  called with the scenario, with an env of it if its one parameter is named ``env`` (so
  ``ppc_marl.policies:PPCPolicy`` works), or with nothing if it takes no argument, and
  returns any of the above.

and returns a :class:`JudgedPolicy`: a batched ``act(rows) -> actions``. Dict policies
are judged one episode at a time (``per_episode``): a stateful dict policy sees one
consistent episode per call sequence, and its ``reset()``, if it has one, is called
before each episode.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..controllers import CONTROLLERS
from ..policies import policy_for
from ..safety import Shield
from ..task.observation import SLOT_SIZE

__all__ = [
    "JudgedPolicy",
    "PolicyError",
    "PolicyMismatch",
    "resolve_policy",
    "model_actor",
    "numpy_actor",
    "narrowed_to",
    "ANALYTIC",
    "SB3_ALGOS",
]

#: Policy names resolved without loading anything.
ANALYTIC = (*CONTROLLERS, "random")


class PolicyError(ValueError):
    """A policy that cannot act on a scenario, or failed while acting.

    The message names the policy, and where it happened: the episode's seed, the step,
    the agent.
    """


class PolicyMismatch(PolicyError):
    """A policy whose declared observation or action size does not fit a scenario.

    It may fit another: the evaluation skips it on this one.
    """


@dataclass(frozen=True)
class JudgedPolicy:
    """A policy in the judge's calling convention.

    Parameters
    ----------
    name : str
        Shown in reports.
    kind : str
        ``analytic``, ``batched``, ``dict``, ``sb3`` or a trained run's ``algo``.
    act : callable
        ``(copies * N, obs_size) float array -> (copies * N, 6)`` actions.
    per_episode : bool
        Run one episode at a time (dict policies).
    reset : callable or None
        Called before each episode when ``per_episode``.
    spec : str or None
        The string it was resolved from (what worker processes can rebuild it from).
    active : callable or None
        For a shielded policy: ``() -> (copies * N,) bool``, the rows of the last ``act``
        call that the shield's safe law acted on.
    """

    name: str
    kind: str
    act: Callable[[np.ndarray], np.ndarray]
    per_episode: bool = False
    reset: Callable[[], None] | None = None
    spec: str | None = None
    active: Callable[[], np.ndarray] | None = None


def _torch_threads() -> None:
    """At most two torch threads, and never more than the process already has.

    Two cores here: torch's default oversubscribes them; the judge's worker processes
    run one each, side by side.
    """
    try:
        import torch
    except ImportError:  # pragma: no cover - only reached with a model, i.e. with torch
        return
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1, torch.get_num_threads())))


def resolve_policy(policy, env, *, batched: bool | None = None, name: str | None = None):
    """Turn ``policy`` (any form of the module docstring) into a :class:`JudgedPolicy`.

    Parameters
    ----------
    policy : str, path, callable or object
        See the module docstring.
    env : ppc_marl environment
        Any env of the scenario being judged (sizes, layout, the analytic policies' env).
    batched : bool, optional
        For a plain callable: ``True`` when it acts on the batched rows; default: the
        callable's ``batched`` attribute, else the dict form.
    name : str, optional
        The name shown in reports (default: from the spec, class or function).

    Returns
    -------
    JudgedPolicy
        ``policy`` itself if it is one already; a :class:`~ppc_marl.safety.Shield`
        bound to ``env``; else a batched ``act`` (``per_episode`` for dict policies).

    Raises
    ------
    PolicyError
        The spec names nothing loadable, or the policy's declared observation/action
        sizes do not fit the scenario (the message names both).
    """
    n, size = env.scenario.n_agents, env.layout.size
    if isinstance(policy, JudgedPolicy):
        return policy
    if isinstance(policy, Shield):
        return _shielded(policy, env, name)
    if isinstance(policy, (str, os.PathLike)):
        return _from_spec(str(policy), env, name)
    label = name or _label(policy)
    if hasattr(policy, "predict"):
        return JudgedPolicy(label, _kind_of(policy), _predict_rows(policy, label, n, size))
    if hasattr(policy, "act") and not callable(policy):
        return _dict_policy(policy.act, policy, label)
    if not callable(policy):
        raise PolicyError(
            f"policy {label!r}: not a policy (needs to be callable, or have predict() or "
            "act(), or be a name, a .zip, a run folder or 'module:function')"
        )
    if batched if batched is not None else bool(getattr(policy, "batched", False)):
        return JudgedPolicy(label, "batched", policy)
    return _dict_policy(policy, policy, label)


def _shielded(sh: Shield, env, name: str | None) -> JudgedPolicy:
    """A :class:`~ppc_marl.safety.Shield` bound to ``env``, in the judge's convention."""
    inner = resolve_policy(sh.policy, env)
    bound = sh.bind(env, inner.act)
    label = name or sh.name or f"shield({inner.name})"

    def act(rows):
        return bound.predict(rows)[0]

    return JudgedPolicy(
        label, f"shielded {inner.kind}", act, spec=sh.spec, active=lambda: bound.active
    )


def _label(policy) -> str:
    if inspect.isfunction(policy) or inspect.ismethod(policy):
        return policy.__name__
    return type(policy).__name__


def _kind_of(policy) -> str:
    module = type(policy).__module__ or ""
    if module.startswith("stable_baselines3"):
        return "sb3"
    if module.startswith("ppc_marl"):
        return "analytic"
    return "batched"


def _dict_policy(call, owner, label: str) -> JudgedPolicy:
    reset = getattr(owner, "reset", None)
    return JudgedPolicy(
        label, "dict", call, per_episode=True, reset=reset if callable(reset) else None
    )


def _space_shape(space) -> tuple | None:
    shape = getattr(space, "shape", None)
    return None if shape is None else tuple(shape)


def _predict_rows(model, label: str, n: int, size: int) -> Callable:
    """``predict``-style object as a batched act; joint when its observation space says so."""
    obs_shape = _space_shape(getattr(model, "observation_space", None))
    act_shape = _space_shape(getattr(model, "action_space", None))
    joint = obs_shape == (n * size,)
    if obs_shape is not None and obs_shape not in ((size,), (n * size,)):
        raise PolicyMismatch(
            f"policy {label!r} expects observations of shape {obs_shape}; this scenario gives "
            f"({size},) per agent (or ({n * size},) joint over its {n} agents)"
        )
    want_act = (n * 6,) if joint else (6,)
    if act_shape is not None and act_shape != want_act:
        raise PolicyMismatch(
            f"policy {label!r} gives actions of shape {act_shape}; this scenario needs "
            f"{want_act} ({'joint over ' + str(n) + ' agents' if joint else 'per agent'})"
        )
    if joint:

        def act_joint(rows):
            out = model.predict(rows.reshape(-1, n * size), deterministic=True)[0]
            return np.asarray(out).reshape(-1, 6)

        return act_joint
    return lambda rows: model.predict(rows, deterministic=True)[0]


def _from_spec(spec: str, env, name: str | None) -> JudgedPolicy:
    if spec.startswith(SHIELD_PREFIX):
        return _shielded(Shield(spec[len(SHIELD_PREFIX) :]), env, name)
    if spec in ANALYTIC:
        pol = policy_for(spec, env)
        act = pol.predict
        return JudgedPolicy(name or spec, "analytic", lambda o: act(o)[0], spec=spec)
    path = Path(spec)
    if path.is_dir() and _rllib_checkpoint(path):
        return _from_rllib(path, env, name, spec)
    if path.is_dir() and (path / ACTOR_FILE).is_file():
        return _from_actor_file(path, env, name, spec)
    if path.suffix == ".zip" or path.is_dir():
        return _from_model_file(path, env, name, spec)
    if ":" in spec:
        made = _call_factory(spec, env)
        judged = resolve_policy(made, env, name=name or spec.rsplit(":", 1)[1])
        return JudgedPolicy(**{**judged.__dict__, "spec": spec})
    raise PolicyError(
        f"policy {spec!r}: not one of {list(ANALYTIC)}, not a .zip or a run folder with "
        "model.zip, and not 'module:function'"
    )


#: A spec ``"shield:<spec>"`` is the policy of ``<spec>`` behind the default shield.
SHIELD_PREFIX = "shield:"

#: A network exported as numpy arrays (``baselines/benchmarl_mappo.py --export``).
ACTOR_FILE = "actor.npz"


def numpy_actor(weights: dict) -> Callable:
    """A tanh MLP as a batched ``act(rows) -> tanh(loc)`` (its deterministic action).

    The last layer's first 6 outputs are a TanhNormal's ``loc``; ``tanh(loc)`` is on
    [-1, 1].

    Parameters
    ----------
    weights : dict of str to array
        ``w0, b0, w1, b1, ...``: layer ``k`` maps ``h`` to ``h @ w_k.T + b_k`` (tanh
        between layers, none after the last).

    Returns
    -------
    callable
        ``act(rows)``: (R, in_size) to (R, 6) float32; ``act.in_size`` is the input
        width (``w0.shape[1]``).

    Examples
    --------
    >>> import numpy as np
    >>> from ppc_marl.evaluation.policy_spec import numpy_actor
    >>> act = numpy_actor({"w0": np.zeros((12, 5)), "b0": np.ones(12)})
    >>> act.in_size, act(np.zeros((2, 5))).shape
    (5, (2, 6))
    """
    layers = [
        (np.asarray(weights[f"w{k}"], np.float64), np.asarray(weights[f"b{k}"], np.float64))
        for k in range(len(weights) // 2)
    ]

    def act(rows):
        h = np.asarray(rows, np.float64)
        for k, (w, b) in enumerate(layers):
            h = h @ w.T + b
            if k < len(layers) - 1:
                h = np.tanh(h)
        return np.tanh(h[:, :6]).astype(np.float32)

    act.in_size = layers[0][0].shape[1]
    return act


def _from_actor_file(path: Path, env, name: str | None, spec: str) -> JudgedPolicy:
    import yaml

    with np.load(path / ACTOR_FILE) as data:
        act = numpy_actor(dict(data))
    cfg_file = path / "config.yaml"
    cfg = (yaml.safe_load(cfg_file.read_text()) or {}) if cfg_file.is_file() else {}
    label = name or cfg.get("name") or path.name
    if act.in_size != env.layout.size:
        act = narrowed_to(act, act.in_size, env, label)
    return JudgedPolicy(label, cfg.get("algo", "mlp"), act, spec=spec)


def narrowed_to(act: Callable, in_size: int, env, label: str) -> Callable:
    """A batched ``act`` that reads ``in_size`` entries per row, on ``env``'s wider rows.

    The first ``own_size + k * SLOT_SIZE`` entries of an observation with more slots are
    exactly the observation with ``k`` slots when no agent has more than ``k``
    neighbours (slots in incident-edge order, the all-zero padding last). Raises
    :class:`PolicyMismatch` for any other size.

    Parameters
    ----------
    act : callable
        A batched ``act(rows)`` on rows of ``in_size`` entries.
    in_size : int
        The observation size ``act`` was trained on.
    env : ppc_marl environment
        The env being judged (its layout and the scenario's largest degree).
    label : str
        The policy's name, for the message.

    Returns
    -------
    callable
        ``act`` on the first ``in_size`` entries of each of ``env``'s rows.

    Raises
    ------
    PolicyMismatch
        Unless ``in_size`` is ``own_size + k * SLOT_SIZE`` with ``k`` at least the
        scenario's largest degree and below the env's ``n_slots``.
    """
    lay, degree = env.layout, env.scenario.graph.max_degree
    k, rest = divmod(in_size - lay.own_size, SLOT_SIZE)
    if rest or not degree <= k < lay.n_slots:
        raise PolicyMismatch(
            f"policy {label!r} expects observations of shape ({in_size},); this scenario "
            f"gives ({lay.size},) per agent ({lay.own_size} own entries and {lay.n_slots} "
            f"neighbour slots of {SLOT_SIZE}; a policy with k slots fits where "
            f"{degree} <= k <= {lay.n_slots})"
        )

    def act_narrowed(rows):
        return act(np.asarray(rows)[:, :in_size])

    return act_narrowed


def _rllib_checkpoint(path: Path) -> bool:
    from ..rl.rllib_run import is_rllib_checkpoint  # no Ray import

    return is_rllib_checkpoint(path)


def _from_rllib(path: Path, env, name: str | None, spec: str) -> JudgedPolicy:
    """An RLlib checkpoint (``baselines/rllib_ppo.py``): its shared policy, mean action."""
    try:
        from ..rl.rllib_run import load_rllib_policy

        model = load_rllib_policy(path)
    except ModuleNotFoundError as exc:
        raise PolicyError(
            f"policy {spec!r} is an RLlib checkpoint: needs the rllib extra ({exc.name} is "
            "missing): pip install 'ppc_marl[rllib]'"
        ) from None
    except FileNotFoundError as exc:
        raise PolicyError(f"policy {spec!r}: {exc}") from None
    label = name or path.name
    n, size = env.scenario.n_agents, env.layout.size
    return JudgedPolicy(label, "rllib_ppo", _predict_rows(model, label, n, size), spec=spec)


def _call_factory(spec: str, env):
    target, attr = spec.rsplit(":", 1)
    try:
        if target.endswith(".py"):
            file = Path(target)
            if not file.is_file():
                raise PolicyError(f"policy {spec!r}: no such file {target}")
            loader = importlib.util.spec_from_file_location(file.stem, file)
            module = importlib.util.module_from_spec(loader)
            loader.loader.exec_module(module)
        else:
            module = importlib.import_module(target)
    except ImportError as exc:
        raise PolicyError(f"policy {spec!r}: cannot import {target!r}: {exc}") from None
    fn = getattr(module, attr, None)
    if fn is None:
        raise PolicyError(f"policy {spec!r}: {target!r} has no attribute {attr!r}")
    if not (inspect.isfunction(fn) or inspect.isclass(fn)):
        return fn  # a policy object itself
    takes = [
        p
        for p in inspect.signature(fn).parameters.values()
        if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    if len(takes) > 1:
        raise PolicyError(
            f"policy {spec!r}: {attr}() must take no argument or one (the scenario), "
            f"it takes {len(takes)}"
        )
    if not takes:
        return fn()
    # one argument: the env when it is named so (a policy class such as PPCPolicy), else
    # the scenario
    return fn(env) if takes[0].name == "env" else fn(env.scenario)


#: ``config.yaml`` ``algo`` values of ``ppc-marl train`` and the SB3 class of each model.
SB3_ALGOS = {
    "ppo": "PPO",
    "ppo_lag": "PPO",
    "residual_ppo": "PPO",
    "dagger": "PPO",
    "sac": "SAC",
    "sacfd": "SAC",
}


def _model_class(zip_path: Path, algo: str | None):
    import stable_baselines3 as sb3

    if algo in SB3_ALGOS:
        return getattr(sb3, SB3_ALGOS[algo])
    if algo is not None:
        raise PolicyError(f"{zip_path.parent}/config.yaml: unknown algo {algo!r}")
    from stable_baselines3.common.save_util import load_from_zip_file

    data, _, _ = load_from_zip_file(zip_path, device="cpu", load_data=True)
    policy_class = str(data.get("policy_class", "")) if data else ""
    for key, cls in (("sac", sb3.SAC), ("td3", sb3.TD3), ("ddpg", sb3.DDPG), ("dqn", sb3.DQN)):
        if f".{key}." in policy_class:
            return cls
    return sb3.PPO  # ActorCriticPolicy: PPO (A2C's files load as PPO's too)


def model_actor(model, env, label: str, algo: str | None = None, beta: float | None = None):
    """A trained model (SB3 ``predict`` style) as a batched ``act(rows) -> actions`` on ``env``.

    ``algo="residual_ppo"`` adds the model's bounded residual (``beta``) to PPC's action,
    as training applied it. Raises :class:`PolicyMismatch` when the model's observation
    or action size does not fit ``env``'s team.

    Parameters
    ----------
    model : object
        Has ``predict(obs, deterministic=True)``; its ``observation_space`` and
        ``action_space`` shapes, if any, are checked (``(N * size,)``: a joint policy).
    env : ppc_marl environment
        The env being judged.
    label : str
        The policy's name, for the messages.
    algo : str, optional
        The run's algorithm; ``"residual_ppo"`` adds the residual to PPC's action.
    beta : float, optional
        The residual's bound (with ``algo="residual_ppo"``).

    Returns
    -------
    callable
        ``act(rows)``: (R, size) observations to (R, 6) actions.

    Raises
    ------
    PolicyMismatch
        If the model's declared observation or action shape does not fit.
    """
    n, size = env.scenario.n_agents, env.layout.size
    act = _predict_rows(model, label, n, size)
    if algo != "residual_ppo":
        return act
    from ..rl.residual import residual_action

    ppc = policy_for("ppc", env)

    def act_residual(rows):
        return residual_action(ppc.predict(rows)[0], act(rows), float(beta))

    return act_residual


def _from_model_file(path: Path, env, name: str | None, spec: str) -> JudgedPolicy:
    folder, zip_path = (path, path / "model.zip") if path.is_dir() else (path.parent, path)
    if not zip_path.is_file():
        raise PolicyError(f"policy {spec!r}: no model file {zip_path}")
    try:
        import stable_baselines3  # noqa: F401
        import yaml
    except ImportError:
        raise PolicyError(
            f"policy {spec!r}: loading a model needs the rl extra (stable-baselines3, torch, "
            "pyyaml): pip install 'ppc_marl[rl]'"
        ) from None
    cfg_file = folder / "config.yaml"
    cfg = {}
    if cfg_file.is_file() and zip_path.name == "model.zip":
        cfg = yaml.safe_load(cfg_file.read_text()) or {}
    _torch_threads()
    algo = cfg.get("algo")
    model = _model_class(zip_path, algo).load(zip_path, device="cpu")
    label = name or cfg.get("name") or (folder.name if path.is_dir() else zip_path.stem)
    act = model_actor(model, env, label, algo, cfg.get("beta"))
    return JudgedPolicy(label, algo or "sb3", act, spec=spec)
