"""Adaptive and fixed-gain motion controllers, one module per control law.

Every module in this package is imported when the block registry is first used, so a new
controller is one new file here with a ``@register("name")`` class; nothing else changes.
"""

import importlib
import pkgutil

for _m in pkgutil.iter_modules(__path__):
    if not _m.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_m.name}")
