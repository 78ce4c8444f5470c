"""Where an env comes from, and how config.yaml says so again in another process.

An env reaches the library in one of these forms; config.yaml records each as its `env`
string (plus trainer fields), which rebuilds it in any process:

- a registered id (`CartPole-v1`): recorded as it is;
- gymnasium's `module:EnvId`: recorded as it is; `module` is imported, then the id made;
- `module:Class` or `module:factory` (an Env subclass or zero-argument factory in an
  importable module): recorded as it is; the object is registered under a generated id;
- an id that a package registers on import: recorded as it is, the package in
  `env_imports` (well-known ones are added by themselves: `ALE/...` -> ale_py);
- (Python) an importable Env class or factory: recorded as `module:QualName`, as above;
- (Python) a class or factory defined in `__main__` or inside a function, a lambda, or an
  Env instance: recorded as a generated `rlplaybook-user/<name>-vN` id, with
  `env_python_only` saying why; only a process that is given the same object again
  (`rlplaybook.load(RUN_DIR, env=...)`) can rebuild it.

Python objects are registered with gymnasium under a generated id in the `rlplaybook-user`
namespace, so the rest of the library (vector envs, evaluation, checkpoints' spaces
check) handles every env the same way, through `gym.make`. An Env *instance* is deep-copied
(once when it is given, that copy then once per env built): each sub-env, the probe env and
every evaluation env is an independent copy of the instance as it was when it was passed,
and the instance itself is never stepped. Its constructor arguments are unknown, so a run
on an instance can only be rebuilt in Python.

Well-known env packages are imported on demand when their ids are asked for (`ALE/...` ->
ale_py, `MiniGrid-...` -> minigrid, ...), and `run.resolve` records that import in
`env_imports`. `env_wrappers` entries (`module:Wrapper` or `{name: module:Wrapper, kwargs:
{...}}`) and `drop_obs_keys` are applied by `make_env`, right after the env is made.
"""

from __future__ import annotations

import copy
import importlib
import importlib.util
import inspect
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, EnvError, close_matches, unknown

USER_NAMESPACE = "rlplaybook-user"

_MODULE_NAME = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
_UNSAFE_ID = re.compile(r"[^\w.-]+")

# top-level module -> what to install (pip package, or rlplaybook extra)
PIP_NAMES = {
    "ale_py": "ale-py",
    "minigrid": "minigrid",
    "mujoco": "mujoco",
    "highway_env": "highway-env",
    "gymnasium_robotics": "gymnasium-robotics",
    "miniworld": "miniworld",
    "shimmy": "shimmy",
    "Box2D": "'gymnasium[box2d]'",
    "cv2": "opencv-python-headless",
}

EXTRAS = {"minigrid": "minigrid", "mujoco": "mujoco"}  # top-level module -> rlplaybook extra

# id prefix -> the package that registers such ids when it is imported
ID_PACKAGES = (
    ("ALE/", "ale_py"),
    ("MiniGrid-", "minigrid"),
    ("BabyAI-", "minigrid"),
    ("MiniWorld-", "miniworld"),
    ("highway-", "highway_env"),
    ("merge-", "highway_env"),
    ("roundabout-", "highway_env"),
    ("parking-", "highway_env"),
    ("intersection-", "highway_env"),
    ("racetrack-", "highway_env"),
    ("PointMaze_", "gymnasium_robotics"),
    ("AntMaze_", "gymnasium_robotics"),
    ("Fetch", "gymnasium_robotics"),
    ("AdroitHand", "gymnasium_robotics"),
    ("HandManipulate", "gymnasium_robotics"),
)

# gymnasium entry-point modules -> the module they need at construction time
_ENTRY_POINT_NEEDS = (("gymnasium.envs.mujoco", "mujoco"), ("gymnasium.envs.box2d", "Box2D"))


def pip_name(module: str) -> str:
    top = module.split(".")[0]
    return PIP_NAMES.get(top, top.replace("_", "-"))


def install_hint(module: str) -> str:
    top = module.split(".")[0]
    if top in EXTRAS:
        return (f"install it with `pip install {PIP_NAMES[top]}` "
                f"(or `pip install 'rlplaybook[{EXTRAS[top]}]'`)")
    if top in PIP_NAMES:
        return f"install it with `pip install {PIP_NAMES[top]}`"
    return (f"install the package that provides it (often `pip install {pip_name(top)}`), or check "
            "the name and PYTHONPATH")


def import_module(name: Any, role: str) -> Any:
    """Import `name`; a one-line EnvError naming the module and what to install if it fails."""
    if not isinstance(name, str) or not _MODULE_NAME.match(name):
        raise EnvError(f"{role}: {name!r} is not a module name (allowed: dotted Python names "
                       "such as 'minigrid' or 'my_pkg.envs')")
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        missing = exc.name or name
        if name == missing or name.startswith(missing + "."):
            raise EnvError(f"{role}: module {name!r} is not installed; {install_hint(missing)}") from None
        raise EnvError(f"{role}: importing module {name!r} failed: module {missing!r} is missing; "
                       f"{install_hint(missing)}") from None
    except Exception as exc:  # noqa: BLE001 - any failure inside the module, as one line
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise EnvError(f"{role}: importing module {name!r} failed: {type(exc).__name__}: {first}") from None


def import_modules(names: Sequence[str], role: str = "env_imports") -> None:
    for name in names:
        import_module(name, f"{role} entry {name!r}" if role == "env_imports" else role)


def package_for_id(env_id: str) -> str | None:
    """The well-known package that registers `env_id` on import, if one does and it is installed."""
    for prefix, module in ID_PACKAGES:
        if env_id.startswith(prefix):
            return module
    return None


def required_imports(env: str, imports: Sequence[str]) -> tuple[str, ...]:
    """`imports`, plus the well-known package an unregistered `env` id comes from (so
    config.yaml records it and every later process imports it too). An id that package
    registered already in this process (it was imported before) is recorded the same way:
    config.yaml does not depend on what happened to be imported first."""
    imports = tuple(imports)
    if not isinstance(env, str) or ":" in env:
        return imports
    module = package_for_id(env)
    if env in gym.registry:
        if module is not None and module not in imports and _registered_by(env, module):
            return (*imports, module)
        return imports
    if module is None or module in imports:
        return imports
    import_modules(imports)
    if env in gym.registry:
        return imports
    if not installed(module):
        raise EnvError(f"env {env!r} comes from module {module!r}, which is not installed; "
                       f"{install_hint(module)}")
    return (*imports, module)


def _registered_by(env_id: str, module: str) -> bool:
    """Whether registered `env_id`'s entry point lives in package `module`."""
    entry = gym.spec(env_id).entry_point
    where = entry if isinstance(entry, str) else getattr(entry, "__module__", "") or ""
    return where.split(":")[0].split(".")[0] == module


def _attr_path(module: Any, qualname: str) -> Any:
    obj = module
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


def resolve_env_id(env: Any, imports: Sequence[str] = (), python_only: str = "") -> str:
    """The gymnasium registry id that `env` names, importing what it needs; EnvError if none.

    `env` is a registered id, `module:EnvId`, `module:Class`/`module:factory`, or an id in
    the `rlplaybook-user` namespace (a Python object registered in this process)."""
    if not isinstance(env, str) or not env:
        raise EnvError(f"env {env!r} is not an env id (allowed: a registered id, module:EnvId, "
                       "module:Class; see `rlplaybook list envs`)")
    import_modules(imports)
    if env in gym.registry:
        return env
    if ":" in env:
        module_name, _, name = env.partition(":")
        module = import_module(module_name, f"env {env!r}")
        if name in gym.registry:
            return name
        obj = _attr_path(module, name) if re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*", name) else None
        if obj is not None:
            if _is_wrapper_class(obj):
                raise EnvError(f"env {env!r}: {module_name}.{name} is a gymnasium.Wrapper, not an env; "
                               "wrappers go in env_wrappers")
            if not _is_env_maker(obj):
                raise EnvError(f"env {env!r}: {module_name}.{name} is a {type(obj).__name__}, not a "
                               "gymnasium.Env subclass or a zero-argument env factory")
            return register_object(obj, path=env)
        makers = [k for k, v in vars(module).items() if not k.startswith("_") and _is_env_class(v)]
        raise EnvError(unknown(f"env id or Env class (after importing {module_name!r})", name,
                               [*gym.registry.keys(), *makers], limit=12))
    if env.startswith(USER_NAMESPACE + "/"):
        why = python_only or "a Python object given to the Python API"
        raise EnvError(
            f"env {env!r} was {why}: it was registered only in the process that trained this run, "
            "so the run reloads only in Python with the same env passed again "
            "(rlplaybook.load(RUN_DIR, env=...), rlplaybook.resume(RUN_DIR, env=...)); to use the "
            "CLI, define the Env class or factory at module level in an importable module")
    message = unknown("env id", env, gym.registry.keys(), limit=12)
    module = package_for_id(env)
    if module is not None and module not in imports:
        message += f"; it would come from package {pip_name(module)} (module {module!r})"
    else:
        message += ("; an id registered by another package needs its module: --env module:EnvId "
                    "or --set env_imports=module")
    raise EnvError(message)


# ---- Python objects as envs ------------------------------------------------------------

def _is_env_class(obj: Any) -> bool:
    return isinstance(obj, type) and issubclass(obj, gym.Env) and not issubclass(obj, gym.Wrapper)


def _is_env_maker(obj: Any) -> bool:
    return _is_env_class(obj) or (callable(obj) and not isinstance(obj, type))


class EnvFactory:
    """Entry point for a zero-argument factory: checks that it returns an Env."""

    def __init__(self, factory: Callable[..., Any], label: str) -> None:
        self.factory, self.label = factory, label

    def __call__(self, **kwargs: Any) -> gym.Env:
        env = self.factory(**kwargs)
        if not isinstance(env, gym.Env):
            raise EnvError(f"env factory {self.label} returned a {type(env).__name__}, not a gymnasium.Env")
        return env


class EnvCopies:
    """Entry point for an Env instance: every env built is a deep copy of the template (a
    copy of the instance taken when it was given)."""

    def __init__(self, template: gym.Env, label: str) -> None:
        self.template, self.label = template, label

    def __call__(self, **kwargs: Any) -> gym.Env:
        extra = {k: v for k, v in kwargs.items() if k != "render_mode" or v is not None}
        if extra:
            raise EnvError(f"env {self.label} is an instance, so it takes no env_kwargs (got "
                           f"{extra!r}); pass its class to set constructor arguments")
        return copy.deepcopy(self.template)


_OWNERS: dict[str, Any] = {}  # generated id -> the object it was registered for


def import_path(obj: Any) -> tuple[str | None, str]:
    """(`module:QualName` that imports back to `obj`, "") or (None, why it does not)."""
    what = "class" if isinstance(obj, type) else "function"
    module, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if not isinstance(module, str) or not isinstance(qual, str):
        return None, f"a {type(obj).__name__} object, which has no importable name"
    if "<lambda>" in qual:
        return None, f"a lambda ({module}.{qual})"
    if module == "__main__":
        return None, (f"{what} {qual} defined in __main__ (a script or notebook), which no other "
                      "process can import")
    if "<locals>" in qual:
        return None, f"{what} {qual.replace('<locals>.', '')} defined inside a function"
    try:
        found = _attr_path(importlib.import_module(module), qual)
    except Exception:  # noqa: BLE001
        found = None
    if found is not obj:
        return None, f"{what} {qual} not importable as {module}:{qual}"
    return f"{module}:{qual}", ""


def _generated_id(base: str) -> str:
    return f"{USER_NAMESPACE}/{_UNSAFE_ID.sub('_', base).strip('_.-') or 'env'}"


def register_object(obj: Any, path: str | None = None, env_id: str | None = None) -> str:
    """Register an Env class, factory or instance with gymnasium; returns its id.

    `path` (`module:QualName`) gives a deterministic id; without it the id is generated from
    the object's name and made unique in this process; `env_id` forces one (reloading a
    Python-only run with the same env passed again)."""
    label = path or getattr(obj, "__qualname__", None) or type(obj).__qualname__
    if isinstance(obj, gym.Env):
        try:
            entry: Any = EnvCopies(copy.deepcopy(obj), f"instance of {type(obj).__qualname__}")
        except Exception as exc:  # noqa: BLE001
            raise ConfigError(f"env instance of {type(obj).__qualname__} cannot be deep-copied "
                              f"({type(exc).__name__}: {str(exc)[:120]}); pass its class or a "
                              "zero-argument factory instead") from None
    elif _is_env_class(obj):
        entry = obj
    elif callable(obj) and not isinstance(obj, type):
        entry = EnvFactory(obj, label)
    else:
        raise ConfigError(env_kind_error(obj))
    if env_id is None:
        if path is not None:
            env_id = _generated_id(path.replace(":", ".")) + "-v0"
        else:
            owner = type(obj) if isinstance(obj, gym.Env) else obj
            base = _generated_id(f"{getattr(owner, '__module__', '')}.{getattr(owner, '__qualname__', 'env')}"
                                 + (".instance" if isinstance(obj, gym.Env) else ""))
            version = 0
            while f"{base}-v{version}" in _OWNERS and _OWNERS[f"{base}-v{version}"] is not obj:
                version += 1
            env_id = f"{base}-v{version}"
            if _OWNERS.get(env_id) is obj and env_id in gym.registry:
                return env_id
    if env_id in gym.registry:
        if path is not None and _OWNERS.get(env_id) is obj:
            return env_id
        del gym.registry[env_id]
    gym.register(id=env_id, entry_point=entry)
    _OWNERS[env_id] = obj
    return env_id


def env_kind_error(env: Any) -> str:
    return (f"env must be an env id string, a gymnasium.Env subclass, an Env instance or a "
            f"zero-argument factory; got {type(env).__name__} {str(env)[:60]!r}")


def env_source(env: Any) -> tuple[str, str]:
    """(what config.yaml records as `env`, why it can only be rebuilt in Python or "").

    A string is returned as it is; a Python object is registered with gymnasium first."""
    if isinstance(env, str):
        return env, ""
    if isinstance(env, type) and not _is_env_class(env):
        raise ConfigError(f"env class {env.__qualname__} is not a gymnasium.Env subclass "
                          "(wrappers go in env_wrappers)")
    if isinstance(env, gym.vector.VectorEnv):
        raise ConfigError("env is a VectorEnv; pass one env (or its class or a factory): "
                          "rlplaybook builds the vector env itself (n_envs)")
    if isinstance(env, gym.Env):
        reason = (f"an instance of {type(env).__qualname__} (its constructor arguments are unknown, "
                  "so each env is a deep copy of it)")
        return register_object(env), reason
    if not callable(env):
        raise ConfigError(env_kind_error(env))
    path, why_not = import_path(env)
    if path is not None:
        register_object(env, path=path)
        return path, ""
    return register_object(env), why_not


def bind_env(recorded: str, env: Any) -> None:
    """Make `env` (the object a Python-only run was trained on) build the run's recorded env."""
    if recorded.startswith(USER_NAMESPACE + "/"):
        if isinstance(env, str):
            raise ConfigError(f"this run's env {recorded!r} was a Python object; pass that object "
                              f"(class, factory or instance), not the string {env!r}")
        if isinstance(env, type) and not _is_env_class(env):
            raise ConfigError(f"env class {env.__qualname__} is not a gymnasium.Env subclass")
        register_object(env, env_id=recorded)
        return
    given, _ = env_source(env)
    if given != recorded:
        raise ConfigError(f"this run was trained on env {recorded!r}; the env passed is {given!r}")


# ---- wrappers by configuration ---------------------------------------------------------

def _wrapper_entry(entry: Any) -> tuple[str, dict[str, Any]]:
    if isinstance(entry, str):
        return entry, {}
    if isinstance(entry, Mapping):
        extra = set(entry) - {"name", "kwargs"}
        if extra or "name" not in entry:
            bad = sorted(map(str, extra)) or ["(no 'name')"]
            raise ConfigError(f"env_wrappers entry {dict(entry)!r}: keys {bad} are not allowed "
                              "(allowed: name, kwargs)")
        kwargs = entry.get("kwargs") or {}
        if not isinstance(kwargs, Mapping) or not all(isinstance(k, str) for k in kwargs):
            raise ConfigError(f"env_wrappers entry {entry['name']!r}: kwargs {kwargs!r} is not a "
                              "mapping of names to values")
        if not isinstance(entry["name"], str):
            raise ConfigError(f"env_wrappers entry name {entry['name']!r} is not a 'module:Wrapper' string")
        return entry["name"], dict(kwargs)
    raise ConfigError(f"env_wrappers entry {entry!r} is a {type(entry).__name__} (allowed: "
                      "'module:Wrapper' or {name: 'module:Wrapper', kwargs: {...}})")


def _is_wrapper_class(obj: Any) -> bool:
    return isinstance(obj, type) and issubclass(obj, gym.Wrapper)


def parse_wrappers(entries: Sequence[Any]) -> list[tuple[str, Any, dict[str, Any]]]:
    """(name, wrapper class or env->env callable, kwargs) per entry; ConfigError for a bad one."""
    out = []
    for entry in entries:
        name, kwargs = _wrapper_entry(entry)
        module_name, sep, attr = name.partition(":")
        if not sep or not attr:
            raise ConfigError(f"env_wrappers entry {name!r} is not 'module:Wrapper' (e.g. "
                              "'gymnasium.wrappers:FlattenObservation')")
        try:
            module = import_module(module_name, f"env_wrappers entry {name!r}")
        except EnvError as exc:
            raise ConfigError(str(exc)) from None
        obj = _attr_path(module, attr)
        if obj is None:
            found = [k for k, v in vars(module).items() if _is_wrapper_class(v)]
            raise ConfigError(unknown(f"wrapper in module {module_name!r} (env_wrappers entry {name!r}):",
                                      attr, found, limit=12))
        if isinstance(obj, type) and not _is_wrapper_class(obj):
            raise ConfigError(f"env_wrappers entry {name!r} is class {obj.__qualname__}, which is not a "
                              "gymnasium.Wrapper subclass (allowed: a Wrapper subclass or a function "
                              "env -> env)")
        if not callable(obj):
            raise ConfigError(f"env_wrappers entry {name!r} is a {type(obj).__name__}, not a gymnasium."
                              "Wrapper subclass or a function env -> env")
        try:
            signature = inspect.signature(obj)
        except (TypeError, ValueError):
            signature = None
        if signature is not None:
            try:  # (bind_partial, then the required ones: tests/reliability greps for socket binds)
                signature.bind_partial(None, **kwargs)
                required = [p.name for p in list(signature.parameters.values())[1:]
                            if p.default is p.empty and p.name not in kwargs
                            and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
                if required:
                    raise TypeError(f"missing required argument {required[0]!r}")
            except TypeError as exc:
                params = [p for p in list(signature.parameters)[1:] if p not in ("args", "kwargs")]
                raise ConfigError(f"env_wrappers entry {name!r}: kwargs {kwargs!r} do not fit it ({exc}; "
                                  f"its arguments after the env: {', '.join(params) or 'none'})") from None
        out.append((name, obj, kwargs))
    return out


def apply_wrappers(env: gym.Env, entries: Sequence[Any], env_label: str) -> gym.Env:
    for name, wrapper, kwargs in parse_wrappers(entries):
        try:
            wrapped = wrapper(env, **kwargs)
        except (EnvError, ConfigError):
            raise
        except Exception as exc:  # noqa: BLE001 - the wrapper's own complaint, as one line
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise EnvError(f"env_wrappers entry {name!r} failed on env {env_label!r}: "
                           f"{type(exc).__name__}: {first}") from None
        if not isinstance(wrapped, gym.Env):
            raise EnvError(f"env_wrappers entry {name!r} returned a {type(wrapped).__name__}, "
                           "not a gymnasium.Env")
        env = wrapped
    return env


def drop_obs_keys(env: gym.Env, keys: Sequence[str], env_label: str) -> gym.Env:
    """Remove `keys` from a Dict observation (gymnasium's FilterObservation on the rest)."""
    space = env.observation_space
    if not isinstance(space, spaces.Dict):
        raise EnvError(f"drop_obs_keys={list(keys)!r} needs a Dict observation; env {env_label!r} "
                       f"observes {space}")
    missing = [k for k in keys if k not in space.spaces]
    if missing:
        hint = close_matches(missing[0], space.spaces)
        raise EnvError(f"drop_obs_keys: key {missing[0]!r} is not in env {env_label!r}'s observation"
                       + (f"; did you mean {hint[0]!r}?" if hint else "")
                       + f" (keys: {', '.join(space.spaces)})")
    keep = [k for k in space.spaces if k not in keys]
    if not keep:
        raise EnvError(f"drop_obs_keys={list(keys)!r} drops every key of env {env_label!r}'s observation")
    return gym.wrappers.FilterObservation(env, keep)


def env_options(cfg: Any) -> dict[str, Any]:
    """The trainer fields that rebuild a run's env, as keyword arguments of make_env,
    make_vec_env and evaluate: the one place that lists them."""
    return {"env_kwargs": dict(getattr(cfg, "env_kwargs", None) or {}),
            "frame_stack": int(getattr(cfg, "frame_stack", 1)),
            "env_imports": tuple(getattr(cfg, "env_imports", ())),
            "env_wrappers": tuple(getattr(cfg, "env_wrappers", ())),
            "drop_obs_keys": tuple(getattr(cfg, "drop_obs_keys", ())),
            "atari_wrappers": str(getattr(cfg, "atari_wrappers", "auto"))}


# ---- observation spaces at the boundary --------------------------------------------------

class TupleAsDict(gym.ObservationWrapper):
    """A Tuple observation as a Dict keyed "0", "1", ... (zero-padded, so gymnasium's sorted
    key order is the tuple's order): the per-key Dict encoders, buffers, normalisation and
    snapshots then handle it unchanged (gymnasium's Blackjack-v1). `make_env` applies it to
    any Tuple observation."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        parts = env.observation_space.spaces
        width = len(str(len(parts) - 1))
        self.keys = [str(i).zfill(width) for i in range(len(parts))]
        self.observation_space = spaces.Dict(dict(zip(self.keys, parts)))

    def observation(self, observation):
        return dict(zip(self.keys, observation))


_DICT_PARTS = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)


def check_obs_space(space: gym.Space, env_label: str) -> None:
    """A Dict observation with a sub-space no encoder reads (Text, nested Dict/Tuple, ...)
    is one EnvError naming the key and the two ways out."""
    if not isinstance(space, spaces.Dict):
        return
    for key, sub in space.spaces.items():
        if not isinstance(sub, _DICT_PARTS):
            text = repr(sub)
            what = text if len(text) <= 60 and " at 0x" not in text else f"a {type(sub).__name__}"
            raise EnvError(
                f"env {env_label!r}: Dict observation key {key!r} is {what}, which no encoder "
                f"reads (allowed per key: Box, Discrete, MultiDiscrete, MultiBinary); drop it with "
                f"--set drop_obs_keys={key} or turn it into one of those with env_wrappers "
                f"(e.g. minigrid.wrappers:ImgObsWrapper keeps only MiniGrid's image)")


# ---- listing -----------------------------------------------------------------------------

def installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def listable_env_ids() -> list[str]:
    """Ids that can be made here: installed well-known env packages imported first, ids whose
    entry point is a placeholder (mujoco-py, shimmy) or needs a missing package hidden."""
    for module in sorted({m for _, m in ID_PACKAGES}):
        if installed(module):
            try:
                importlib.import_module(module)
            except Exception:  # noqa: BLE001 - a broken package just lists nothing
                continue
    out = []
    for env_id, spec in gym.registry.items():
        entry = spec.entry_point
        if callable(entry) and getattr(entry, "__name__", "").startswith("_raise_"):
            continue
        if isinstance(entry, str):
            needs = [m for prefix, m in _ENTRY_POINT_NEEDS if entry.startswith(prefix)]
            if needs and not installed(needs[0]):
                continue
        out.append(env_id)
    return sorted(out)
