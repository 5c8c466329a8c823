"""Every plugin group pilotsim reads, listed for ``pilotsim plugins``."""

from __future__ import annotations

from typing import Any

from pilotsim.forcing import registry as forcing_registry


def plugin_listing() -> dict[str, Any]:
    plugins, problems = forcing_registry.discover()
    rows = [{"name": p.name, "distribution": p.distribution, "version": p.version, "target": p.target}
            for p in sorted(plugins.values(), key=lambda p: p.name)]
    return {
        "plugins": {forcing_registry.GROUP: rows},
        "problems": [{"group": forcing_registry.GROUP, "name": p.name, "distribution": p.distribution,
                      "reason": p.reason} for p in problems],
    }
