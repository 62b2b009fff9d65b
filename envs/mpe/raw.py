"""The two-stage scenarios' raw env: mpe2's ``SimpleEnv`` over a :class:`~.core.TwoStageScenario`,
with the scenario's infos after every reset and step and the shield's view (:meth:`TwoStageEnv.snapshot`,
:meth:`TwoStageEnv.scenario_model`); its constants and its shield's backup from the STL spec file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
from gymnasium.utils import EzPickle
from mpe2._mpe_utils.simple_env import SimpleEnv
from pydantic import Field
from pydantic.dataclasses import dataclass as pydantic_dataclass

from envs.specs import spec_path
from stlmarl.checks import STRICT, ConfigError, Finite, PositiveInt, check
from stlmarl.stl import Spec, STLError, load_spec

from .core import Frame, TwoStageScenario, frame_signals
from .model import DEFAULT_BACKUP, GAP_SIGNALS, MPEModel


def backup_of(spec: Spec, source: str | Path) -> str:
    """The spec's ``shield.backup`` (default ``brake``), checked against the gap signal its
    formulas read: each backup's barrier is its own signal (:data:`.model.GAP_SIGNALS`)."""
    backup = spec.shield.get("backup", DEFAULT_BACKUP)
    for other, signal in GAP_SIGNALS.items():
        readers = [f.name for f in spec.formulas if signal in f.formula.signals]
        if other != backup and readers:
            raise STLError(
                f"{source}: shield.backup is {backup!r}"
                + (" (the default)" if "backup" not in spec.shield else "")
                + f", whose barrier signal is {GAP_SIGNALS[backup]!r}; formula(s) {', '.join(readers)} read "
                f"{signal!r}, the {other!r} backup's: read {GAP_SIGNALS[backup]!r} or set shield.backup: {other}"
            )
    return backup


#: the spec constants a scenario reads: the visited and covered radii, the least spawn spacing
SPEC_CONSTANTS = ("eps_1", "eps_2", "D_safe")


@pydantic_dataclass(config=STRICT)
class MPEConfig:
    """The two-stage MPE envs' numeric keywords, with mpe2's defaults (checked by
    :class:`TwoStageEnv`: ``simple_spread2.N: must be > 0, got 0``)."""

    N: PositiveInt = 3
    local_ratio: Annotated[float, Field(ge=0, le=1)] = 0.5
    max_cycles: PositiveInt = 25
    c1: Finite = 1.0
    c2: Finite = 0.1
    collision_penalty: Finite = 1.0


class TwoStageEnv(SimpleEnv, EzPickle):
    """mpe2's ``SimpleEnv`` with the scenario's infos after every reset and step, and the
    shield's view: :meth:`snapshot` and :meth:`scenario_model`. Discrete actions only. A
    scenario's ``raw_env`` names its ``Scenario`` class and its env name; the arguments are
    its module docstring's."""

    scenario_class: type[TwoStageScenario]
    env_name: str
    spec: str  # the default STL spec (envs/specs/<spec>.yaml) whose eps_1, eps_2 and D_safe the scenario uses

    def __init__(
        self,
        N: int = 3,  # noqa: N803 (mpe2's argument name)
        *,
        local_ratio: float = 0.5,
        max_cycles: int = 25,
        c1: float = 1.0,
        c2: float = 0.1,
        collision_penalty: float = 1.0,
        render_mode: str | None = None,
        dynamic_rescaling: bool = True,
        spec: str | Path | None = None,
    ) -> None:
        values = {"N": N, "local_ratio": local_ratio, "max_cycles": max_cycles, "c1": c1, "c2": c2}
        check(MPEConfig, {**values, "collision_penalty": collision_penalty}, self.spec, error=ConfigError)
        EzPickle.__init__(
            self,
            N=N,
            local_ratio=local_ratio,
            max_cycles=max_cycles,
            c1=c1,
            c2=c2,
            collision_penalty=collision_penalty,
            render_mode=render_mode,
            dynamic_rescaling=dynamic_rescaling,
            spec=spec,
        )
        spec_file = spec or spec_path(self.spec)
        loaded = load_spec(spec_file)
        constants = loaded.constants
        backup = backup_of(loaded, spec_file)
        missing = [name for name in SPEC_CONSTANTS if name not in constants]
        if missing:
            raise STLError(
                f"{spec_file}: {self.env_name} reads the constant(s) {', '.join(missing)} from its spec; "
                f"the spec defines {', '.join(sorted(constants)) or 'none'}"
            )
        scenario = self.scenario_class(
            c1=c1,
            c2=c2,
            collision_penalty=collision_penalty,
            eps_first=constants["eps_1"],
            eps_second=constants["eps_2"],
            spacing=constants["D_safe"],
        )
        SimpleEnv.__init__(
            self,
            scenario=scenario,
            world=scenario.make_world(N),
            max_cycles=max_cycles,
            render_mode=render_mode,
            local_ratio=local_ratio,
            dynamic_rescaling=dynamic_rescaling,
        )
        # an instance dict: mpe2's envs write their name into SimpleEnv's class-level one
        self.metadata = {**SimpleEnv.metadata, "name": self.env_name, "render_modes": ["rgb_array"]}
        self._model = MPEModel(
            N,
            sizes=np.array([a.size for a in self.world.agents]),
            dt=self.world.dt,
            damping=self.world.damping,
            mass=self.world.agents[0].mass,
            contact_force=self.world.contact_force,
            contact_margin=self.world.contact_margin,
            backup=backup,
        )
        self._scene_of: Frame | None = None  # the frame whose scene _scene_cache holds
        self._scene_cache: tuple = ()

    @property
    def horizon(self) -> int:
        """Env steps of a whole episode (``max_cycles``; :func:`stlmarl.metrics.episode_horizon`)."""
        return self.max_cycles

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        super().reset(seed=seed, options=options)
        if not self.world.place_only:
            self._write_infos()

    def _execute_world_step(self) -> None:
        super()._execute_world_step()
        self._write_infos()

    def stl_signals(self) -> dict[str, np.ndarray]:
        """The spec's signals now, ``[N]`` each (:func:`frame_signals`)."""
        return frame_signals(self.scenario, self._model.gap_signal, self.world.frame, self._scene()[0])

    def _write_infos(self) -> None:
        self.infos = self.scenario.infos(self.world, self.stl_signals())

    def snapshot(self):
        """The agents' positions and velocities with their dividing lines
        (:class:`envs.mpe.model.Snapshot`)."""
        return self._scene()[1]

    def _scene(self):
        """The current frame's backup gaps and snapshot (:meth:`MPEModel.scene`), computed once
        per frame: the infos and the shield read the same step's scene."""
        frame = self.world.frame
        if self._scene_of is not frame:
            self._scene_of, self._scene_cache = frame, self._model.scene(frame.position, frame.velocity)
        return self._scene_cache

    def scenario_model(self) -> MPEModel:
        """The shield's model of this env (:class:`envs.mpe.model.MPEModel`)."""
        return self._model
