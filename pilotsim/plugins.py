"""Every plugin group pilotsim reads, listed for ``pilotsim plugins``."""

from __future__ import annotations

from typing import Any

from pilotsim import effects
from pilotsim.forcing import registry as forcing_registry


def plugin_listing() -> dict[str, Any]:
    out: dict[str, Any] = {"plugins": {}, "problems": []}
    for group, discover in ((forcing_registry.GROUP, forcing_registry.discover), (effects.GROUP, effects.discover)):
        plugins, problems = discover()
        out["plugins"][group] = [{"name": p.name, "distribution": p.distribution, "version": p.version,
                                  "target": p.target} for p in sorted(plugins.values(), key=lambda p: p.name)]
        out["problems"] += [{"group": group, "name": p.name, "distribution": p.distribution, "reason": p.reason}
                            for p in problems]
    return out
