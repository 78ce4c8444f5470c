"""Plain-data snapshots of live objects (env wrapper chains, buffers) for exact resume.

A snapshot walks an object's attributes and keeps those that are plain data: numbers,
bools, None, strings, numpy arrays and scalars, `np.random.Generator` bit-generator
states, and tuples / lists / dicts / sets / deques of those. Arrays become torch tensors,
so a checkpoint holding snapshots still loads with `torch.load(weights_only=True)` and
restoring one never runs code: values are written back onto freshly built objects by the
same attribute path (arrays copied in place, so views such as FrameStack's stay views).

Static parts that are rebuilt identically (spaces, the env spec, functions, the wrapped
`env` link, which the walk follows instead) are skipped. Anything else (a MuJoCo `MjData`,
a Box2D world, a socket) makes the object uncapturable: `Uncapturable` names the
attribute, and the caller falls back to an approximate resume.
"""

from __future__ import annotations

import types
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rlplaybook.core.errors import CheckpointError

# rebuilt from the env id and kwargs, never state
_SKIPPED_NAMES = frozenset({"env", "spec", "_cached_spec", "_saved_kwargs", "metadata", "_metadata"})
_SKIPPED_TYPES = (gym.Space, gym.envs.registration.EnvSpec, types.FunctionType, types.MethodType,
                  types.BuiltinFunctionType, types.ModuleType, type)
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


class Uncapturable(Exception):
    """An attribute holds an object whose state cannot be saved as plain data."""


def encode(value: Any, path: str) -> Any:
    """Plain data as itself; arrays as tensors; containers as (tag, payload) tuples."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise Uncapturable(f"{path} is an object array")
        if value.dtype.kind in "SU":  # text maps (FrozenLake's desc) are not tensors
            return ("textarray", value.dtype.str, value.tolist())
        return torch.from_numpy(np.array(value, copy=True, order="C"))
    if isinstance(value, bytes):
        return ("bytes", value.hex())
    if isinstance(value, np.generic):
        if value.dtype.hasobject:
            raise Uncapturable(f"{path} is an object scalar")
        return ("npscalar", value.dtype.str, value.item())
    if isinstance(value, np.random.Generator):
        return ("generator", _plain_copy(value.bit_generator.state))
    if isinstance(value, tuple):
        return ("tuple", [encode(v, f"{path}[{i}]") for i, v in enumerate(value)])
    if isinstance(value, list):
        return ("list", [encode(v, f"{path}[{i}]") for i, v in enumerate(value)])
    if isinstance(value, deque):
        return ("deque", value.maxlen, [encode(v, f"{path}[{i}]") for i, v in enumerate(value)])
    if isinstance(value, (set, frozenset)):
        return ("set", [encode(v, f"{path}{{}}") for v in value])
    if isinstance(value, dict):
        return ("dict", [(encode(k, f"{path} key"), encode(v, f"{path}[{k!r}]")) for k, v in value.items()])
    raise Uncapturable(f"{path} holds a {type(value).__module__}.{type(value).__name__}")


def decode(value: Any) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, torch.Tensor):
        return value.numpy().copy()
    if isinstance(value, np.ndarray):
        return value.copy()
    if not isinstance(value, tuple) or not value or not isinstance(value[0], str):
        raise CheckpointError(f"env snapshot holds an unknown value {type(value).__name__}")
    tag = value[0]
    if tag == "npscalar":
        dtype = np.dtype(value[1])
        if dtype.hasobject:
            raise CheckpointError("env snapshot holds an object dtype")
        return dtype.type(value[2])
    if tag == "textarray":
        dtype = np.dtype(value[1])
        if dtype.kind not in "SU":
            raise CheckpointError(f"env snapshot text array has dtype {dtype}")
        return np.array(value[2], dtype=dtype)
    if tag == "bytes":
        return bytes.fromhex(value[1])
    if tag == "generator":
        return _generator(value[1])
    if tag == "tuple":
        return tuple(decode(v) for v in value[1])
    if tag == "list":
        return [decode(v) for v in value[1]]
    if tag == "deque":
        return deque((decode(v) for v in value[2]), maxlen=value[1])
    if tag == "set":
        return {decode(v) for v in value[1]}
    if tag == "dict":
        return {decode(k): decode(v) for k, v in value[1]}
    raise CheckpointError(f"env snapshot holds an unknown tag {tag!r}")


def _plain_copy(state: Any) -> Any:
    if isinstance(state, dict):
        return {k: _plain_copy(v) for k, v in state.items()}
    if isinstance(state, np.ndarray):  # MT19937 keeps its key as an array
        return torch.from_numpy(state.copy())
    return state


def _generator(state: dict[str, Any]) -> np.random.Generator:
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise CheckpointError(f"env snapshot names bit generator {name!r}; allowed: {_BIT_GENERATORS}")
    bit_gen = getattr(np.random, name)()
    bit_gen.state = _numpy_state(state)
    return np.random.Generator(bit_gen)


def _numpy_state(state: Any) -> Any:
    if isinstance(state, dict):
        return {k: _numpy_state(v) for k, v in state.items()}
    if isinstance(state, torch.Tensor):
        return state.numpy()
    return state


def capture_object(obj: Any, path: str) -> dict[str, Any]:
    """{attribute: encoded value} of `obj`'s plain-data attributes."""
    out = {}
    for name, value in vars(obj).items():
        if name in _SKIPPED_NAMES or isinstance(value, _SKIPPED_TYPES):
            continue
        out[name] = encode(value, f"{path}.{name}")
    return out


def restore_object(obj: Any, state: dict[str, Any]) -> None:
    for name, saved in state.items():
        value = decode(saved)
        current = getattr(obj, name, None)
        if (isinstance(current, np.ndarray) and isinstance(value, np.ndarray)
                and current.shape == value.shape and current.dtype == value.dtype):
            current[...] = value  # in place: other attributes may be views of it
        elif isinstance(current, np.random.Generator) and isinstance(value, np.random.Generator):
            current.bit_generator.state = value.bit_generator.state  # shared with spaces/wrappers
        else:
            setattr(obj, name, value)


def wrapper_chain(env: Any) -> list[Any]:
    chain = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    return chain


def capture_env(env: Any) -> dict[str, Any]:
    """Each level of the wrapper chain, outermost first, by class name and plain attributes."""
    levels = []
    for depth, obj in enumerate(wrapper_chain(env)):
        name = type(obj).__name__
        levels.append({"class": name, "attrs": capture_object(obj, f"{name}(depth {depth})")})
    return {"chain": levels}


def restore_env(env: Any, snapshot: dict[str, Any]) -> None:
    chain = wrapper_chain(env)
    saved = snapshot["chain"]
    names, saved_names = [type(o).__name__ for o in chain], [lv["class"] for lv in saved]
    if names != saved_names:
        raise CheckpointError(f"env snapshot is of wrapper chain {saved_names}, this env is {names}")
    for obj, level in zip(chain, saved):
        restore_object(obj, level["attrs"])
