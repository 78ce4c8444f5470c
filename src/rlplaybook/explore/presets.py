"""The exploration cookbook's rows as named presets (docs/exploration.md, "Cookbook presets"): YAML files
in `rlplaybook/presets/exploration/`, each one row's starter settings, used as a config layer:

    rlplaybook train dqn --env rlplaybook/DeepSea-v0 --config "$(python -c \
        'from rlplaybook.explore.presets import preset_path; print(preset_path("count_bonus"))')"

or `run.resolve(algo, env, config_file=preset_path(name))`. Later layers (--set) still win.
"""

from __future__ import annotations

from importlib import resources

from rlplaybook.core.errors import ConfigError, unknown

# preset name -> the algorithms whose fields it sets
EXPLORATION_PRESETS: dict[str, tuple[str, ...]] = {
    "epsilon_greedy": ("dqn",),
    "boltzmann": ("dqn",),
    "noisy_nets": ("dqn",),
    "bootstrapped": ("dqn",),
    "entropy_decay": ("ppo", "a2c"),
    "sac_temperature": ("sac",),
    "count_bonus": ("any",),
    "simhash_bonus": ("any",),
    "pseudocount_bonus": ("any",),
    "icm_curiosity": ("any",),
    "rnd": ("any",),
    "rnd_two_heads": ("ppo",),
    "param_noise": ("ppo",),
    "lagrangian": ("any",),
}


def preset_path(name: str) -> str:
    if name not in EXPLORATION_PRESETS:
        raise ConfigError(unknown("exploration preset", name, EXPLORATION_PRESETS))
    return str(resources.files("rlplaybook.presets").joinpath("exploration", f"{name}.yaml"))
