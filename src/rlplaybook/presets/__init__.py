"""Shipped YAML presets: presets/<algo>/<env id with / as __>.yaml, chosen by --env."""
