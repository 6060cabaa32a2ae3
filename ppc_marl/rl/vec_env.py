"""The batched env as a stable-baselines3 ``VecEnv``: one entry per (copy, agent).

``SharedPolicyVecEnv("default", n_copies=1024)`` is
:class:`~ppc_marl.environments.batch.FormationBatchEnv` (see there for the layout of
entries, autoreset, seeding, the per-step ``last_*`` arrays and the compiled step) plus
the attribute plumbing SB3 calls
(``get_attr``, ``set_attr``, ``env_method``, ``env_is_wrapped``). Importing it imports
SB3 and torch (about 190 MB); the batched env alone does not.
"""

from __future__ import annotations

from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..environments.batch import FormationBatchEnv
from ..environments.teams import TeamBatchEnv
from ..scenario import Scenario

__all__ = ["SharedPolicyVecEnv", "TeamsVecEnv"]


class SharedPolicyVecEnv(FormationBatchEnv, VecEnv):
    """``n_copies`` teams of a scenario as one SB3 VecEnv with an entry per agent.

    Parameters
    ----------
    scenario : str or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    n_copies : int
        Number of independent teams B; ``num_envs = B * N``.
    seed : int, optional
        Seeds copy ``b`` with ``seed + b`` at the first ``reset()``.
    autoreset : bool
        ``False`` freezes a finished copy.
    **env_kwargs
        As :class:`~ppc_marl.environments.batch.FormationBatchEnv`.

    Raises
    ------
    TypeError, ValueError
        As :class:`~ppc_marl.environments.batch.FormationBatchEnv`.
    """

    def __init__(
        self,
        scenario: str | Scenario = "default",
        n_copies: int = 1,
        seed: int | None = None,
        autoreset: bool = True,
        **env_kwargs,
    ):
        FormationBatchEnv.__init__(self, scenario, n_copies, seed, autoreset, **env_kwargs)
        VecEnv.__init__(self, self.num_envs, self.observation_space, self.action_space)

    def get_images(self):
        """SB3 VecEnv.get_images: one frame, copy 0's (every entry shares the env).

        Returns
        -------
        list of ndarray
            ``[self.render()]``: one (height, width, 3) uint8 frame.
        """
        return [self.render()]

    #: Attributes ``set_attr`` may change (for every entry at once: they share the env).
    SETTABLE = ("max_cycles",)

    # attribute plumbing SB3 expects; every entry shares the same scenario and options
    def get_attr(self, attr_name, indices=None):
        """SB3 VecEnv.get_attr: the attribute of this env (else of its template env).

        Parameters
        ----------
        attr_name : str
            The attribute's name.
        indices : int or sequence of int, optional
            Entries (default: all ``num_envs``).

        Returns
        -------
        list
            The one shared value, once per entry of ``indices``.
        """
        src = (
            self if hasattr(type(self), attr_name) or attr_name in self.__dict__ else self.template
        )
        return [getattr(src, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        """SB3 VecEnv.set_attr: set a shared attribute (``SETTABLE``) for every entry.

        Parameters
        ----------
        attr_name : str
            One of ``SETTABLE``.
        value : object
            Its new value (validated by the attribute's setter).
        indices : int or sequence of int, optional
            None, or every entry.

        Raises
        ------
        AttributeError
            If ``attr_name`` is not in ``SETTABLE``.
        ValueError
            If ``indices`` names only some of the entries.
        """
        if attr_name not in self.SETTABLE:
            raise AttributeError(
                f"{type(self).__name__} cannot set {attr_name!r} (its entries share one env); "
                f"settable: {', '.join(self.SETTABLE)}"
            )
        if indices is not None and len(self._indices(indices)) != self.num_envs:
            raise ValueError(f"{attr_name} is shared by every entry: set it with indices=None")
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        """SB3 VecEnv.env_method: call a method of the template env once per entry.

        Parameters
        ----------
        method_name : str
            The method of the template ``FormationParallelEnv``.
        *method_args
            Its positional arguments.
        indices : int or sequence of int, optional
            Entries (default: all ``num_envs``).
        **method_kwargs
            Its keyword arguments.

        Returns
        -------
        list
            The call's result for each entry of ``indices``.
        """
        fn = getattr(self.template, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        """SB3 VecEnv.env_is_wrapped: no entry is wrapped.

        Parameters
        ----------
        wrapper_class : type
            A Gymnasium wrapper class.
        indices : int or sequence of int, optional
            Entries (default: all ``num_envs``).

        Returns
        -------
        list of bool
            False for each entry of ``indices``.
        """
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices


class TeamsVecEnv(TeamBatchEnv, VecEnv):
    """A team distribution's batched env as an SB3 VecEnv with an entry per agent.

    :class:`~ppc_marl.environments.teams.TeamBatchEnv` (copies of different sizes and
    trees from a team distribution) plus SB3's attribute plumbing, as
    :class:`SharedPolicyVecEnv`.

    Parameters
    ----------
    teams : TeamDistribution or dict
        The distribution (a dict: ``TeamDistribution.from_spec``).
    n_copies : int
        Copies (at least 1).
    seed : int, optional
        Seeds copy ``b`` with ``seed + b`` at the first ``reset()``.
    autoreset : bool
        As :class:`~ppc_marl.environments.batch.FormationBatchEnv`.
    **env_kwargs
        As :class:`~ppc_marl.environments.teams.TeamBatchEnv`.

    Raises
    ------
    TypeError, ValueError
        As :class:`~ppc_marl.environments.teams.TeamBatchEnv`.
    """

    def __init__(self, teams, n_copies: int = 1, seed=None, autoreset: bool = True, **env_kwargs):
        TeamBatchEnv.__init__(self, teams, n_copies, seed, autoreset, **env_kwargs)
        VecEnv.__init__(self, self.num_envs, self.observation_space, self.action_space)

    SETTABLE = SharedPolicyVecEnv.SETTABLE
    get_attr = SharedPolicyVecEnv.get_attr
    set_attr = SharedPolicyVecEnv.set_attr
    env_method = SharedPolicyVecEnv.env_method
    env_is_wrapped = SharedPolicyVecEnv.env_is_wrapped
    _indices = SharedPolicyVecEnv._indices

    def get_images(self):
        """SB3 VecEnv.get_images: none (the env does not render).

        Returns
        -------
        list
            Empty.
        """
        return []
