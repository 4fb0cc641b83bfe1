"""How visual MPC obtains the world model's context c for each env: :class:`PlanningContext`.

Three sources, one per kind of world model:

* ``"encoder"`` (EVF): E_φ(c | S) of the env's support set (:class:`~evf_rl.modules.planners.SupportSet`),
  with the observed context frames for an encoder that reads the query's frames; zeros (the prior's
  mean) without a support set. An encoding is reused while the support set is unchanged (unless the
  encoder reads the observed frames, which change every push).
* ``"oracle"``: the object's true hidden properties, read from the privileged observations
  ``"object_properties"`` and ``"object_pose"``: an upper bound by definition.
* ``"none"``: a model without c (SAVP) and the simulator.

Reference: EVF paper §Method (Overview) and §Real World Pushing (c from the object's experience).
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from evf_rl.modules.planners.experience import Support

__all__ = ["PlanningContext"]

Source = Literal["auto", "encoder", "oracle", "none"]


class PlanningContext:
    """Where a policy's c comes from (module docstring).

    Args:
        source: ``"auto"`` (default: from the world model, ``"none"`` for SAVP, ``"oracle"`` for the
            oracle, ``"encoder"`` otherwise), ``"encoder"``, ``"oracle"`` or ``"none"``.
        properties_key, object_pose_key: the oracle's privileged observations (``[P]``, ``[3]``).

    Examples:
        >>> from evf_rl.modules import make_world_model
        >>> wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4)
        >>> PlanningContext().bind(wm).source
        'none'
    """

    def __init__(self, source: Source = "auto", *, properties_key: NestedKey = "object_properties",
                 object_pose_key: NestedKey = "object_pose") -> None:
        if source not in ("auto", "encoder", "oracle", "none"):
            raise ValueError(f"source: expected 'auto', 'encoder', 'oracle' or 'none', got {source!r}")
        self.source: Source = source
        self.properties_key, self.object_pose_key = properties_key, object_pose_key

    def bind(self, world_model: torch.nn.Module | None) -> PlanningContext:
        """Resolves ``"auto"`` for ``world_model`` (``None``: the simulator) and checks that it fits; returns self.

        Raises:
            ValueError: a source the model cannot use, or the oracle's look-alike control (it reads
                properties that :class:`~evf_rl.envs.PushingEnv` does not observe).
        """
        kind = "none" if world_model is None or world_model.context_dim == 0 else getattr(world_model, "kind", "evf")
        wanted = {"none": "none", "oracle": "oracle"}.get(kind, "encoder")
        if self.source == "auto":
            self.source = wanted
        elif self.source != wanted:
            raise ValueError(f"PlanningContext: source {self.source!r} does not fit a {kind!r} model "
                             f"(expected {wanted!r})")
        source = getattr(world_model, "context_source", None)
        if self.source == "oracle" and getattr(source, "properties", "true") == "look-alike":
            raise ValueError("VisualMPCPolicy: the oracle's look-alike control reads the mean properties of the "
                             "object's look-alike group, which PushingEnv does not observe; plan with another oracle")
        self.reads_support_action = bool(getattr(source, "support_action", False))
        self.reads_frames = int(getattr(source, "query_frames", 0)) > 0
        return self

    @property
    def privileged_keys(self) -> list[NestedKey]:
        """The privileged observations this source reads (the oracle's)."""
        return [self.properties_key, self.object_pose_key] if self.source == "oracle" else []

    def context(self, world_model: Any, observation: TensorDictBase, *, support: Support | None,
                frames: torch.Tensor, version: int | None = None, cache: dict | None = None,
                device: torch.device | str = "cpu") -> torch.Tensor | None:
        """The c ``[Dc]`` to plan with from one env's observation (batch ``[]``); None without c.

        Args:
            world_model: the bound model.
            observation: the env's observation (the oracle reads its privileged keys).
            support: the env's support set now (``"encoder"``).
            frames: the observed context frames ``[Tc, 3, S, S]`` (an encoder that reads them).
            version: the support set's version (:meth:`SupportSet.version`); with ``cache``, an encoding
                of the same version is reused.
            cache: a dict this call may keep the encoding in (one per env).
            device: where c is computed.

        Raises:
            KeyError: the oracle without its privileged observations.
        """
        if self.source == "none":
            return None
        if self.source == "oracle":
            missing = [k for k in self.privileged_keys if k not in observation.keys(True, True)]
            if missing:
                raise KeyError(f"VisualMPCPolicy: the oracle's c needs the privileged observations {missing}")
            batch = TensorDict({world_model.properties_key: observation.get(self.properties_key).float().reshape(1, -1),
                                world_model.object_pose_key: observation.get(self.object_pose_key).float().reshape(1, 1, 3)},
                               [1])
            return world_model.oracle_context(batch.to(device))[0]
        if support is None:
            return torch.zeros(world_model.context_dim, device=device)  # no experience: the prior's mean
        reuse = cache is not None and not self.reads_frames and version is not None
        if reuse and cache.get("version") == version:
            return cache["c"]
        pixels, action = support
        action = action[None].to(device) if self.reads_support_action and action is not None else None
        query = frames[None].to(device) if self.reads_frames else None
        c = world_model.encode_context(pixels[None].to(device), action, query)[0][0]
        if reuse:
            cache["version"], cache["c"] = version, c
        return c
