"""The deterministic action of an SB3 ``MlpPolicy`` as a few numpy matrix products.

SB3's ``model.predict`` computes the same action, but a call costs about 0.1-0.2 ms in tensor
conversions, ``no_grad`` and checks, ten times the arithmetic of a small MLP on a handful of
robots; the benchmark compares policies by compute per action, so the learned policies act
through this instead. :func:`numpy_actor` returns None for any policy it does not recognise,
and the caller falls back to ``predict``; tests check both give the same actions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_ACTIVATIONS = {
    "Tanh": np.tanh,
    "ReLU": lambda x: np.maximum(x, 0.0, out=x),
}


def clip_in_place(x: np.ndarray, low: Any, high: Any) -> np.ndarray:
    """``np.clip(x, low, high)`` written into ``x``: two ufuncs, a third of np.clip's call overhead on a few rows."""
    return np.minimum(np.maximum(x, low, out=x), high, out=x)


class NumpyActor:
    """``obs (K, d) -> actions (K, a)``: linear layers with activations, then clip or tanh-and-rescale."""

    def __init__(
        self, layers: list[tuple[np.ndarray, np.ndarray, Any]], low: np.ndarray, high: np.ndarray, squash: bool
    ):
        self.layers, self.low, self.high, self.squash = layers, low, high, squash

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        # in place where it can be: on a handful of robots each numpy call costs more than its arithmetic
        x = np.asarray(obs, dtype=np.float32)
        for weight, bias, activation in self.layers:
            x = x @ weight
            x += bias
            if activation is not None:
                x = activation(x)
        if self.squash:  # SAC: tanh, then from [-1, 1] onto the action box (SB3's unscale_action)
            return self.low + 0.5 * (np.tanh(x) + 1.0) * (self.high - self.low)
        return clip_in_place(x, self.low, self.high)


def _mlp(modules: Any) -> list[tuple[np.ndarray, np.ndarray, Any]] | None:
    """``[(W^T, b, activation)]`` of a torch Sequential of Linear layers each followed by an optional activation."""
    import torch

    layers: list[tuple[np.ndarray, np.ndarray, Any]] = []
    for module in modules:
        if isinstance(module, torch.nn.Linear):
            weight = module.weight.detach().cpu().numpy().astype(np.float32).T.copy()
            bias = (
                module.bias.detach().cpu().numpy().astype(np.float32)
                if module.bias is not None
                else np.zeros(weight.shape[1], np.float32)
            )
            layers.append((weight, bias, None))
        elif type(module).__name__ in _ACTIVATIONS and layers and layers[-1][2] is None:
            layers[-1] = (layers[-1][0], layers[-1][1], _ACTIVATIONS[type(module).__name__])
        else:
            return None
    return layers


def numpy_actor(model: Any) -> NumpyActor | None:
    """The numpy form of ``model``'s deterministic action (PPO or SAC ``MlpPolicy`` on flat Box observations), else None."""
    try:
        from stable_baselines3.common.torch_layers import FlattenExtractor
    except ImportError:  # pragma: no cover - the rl extra is what loads models at all
        return None
    policy = getattr(model, "policy", None)
    space = getattr(model, "action_space", None)
    if policy is None or getattr(space, "shape", None) is None or len(model.observation_space.shape) != 1:
        return None
    low, high = space.low.astype(np.float32), space.high.astype(np.float32)
    actor = getattr(policy, "actor", None)
    if actor is not None:  # SAC
        if getattr(actor, "use_sde", True) or not isinstance(actor.features_extractor, FlattenExtractor):
            return None
        body, head = _mlp(actor.latent_pi), _mlp([actor.mu])
        return None if body is None or head is None else NumpyActor(body + head, low, high, squash=True)
    if not hasattr(policy, "mlp_extractor") or getattr(policy, "use_sde", True) or policy.squash_output:
        return None
    if not isinstance(policy.pi_features_extractor, FlattenExtractor):
        return None
    body, head = _mlp(policy.mlp_extractor.policy_net), _mlp([policy.action_net])
    return None if body is None or head is None else NumpyActor(body + head, low, high, squash=False)
