"""Tree templates: procedural (Weber & Penn) and imported (OBJ)."""
from .template import TreeTemplate
from .weber_penn import PRESETS, generate

__all__ = ["TreeTemplate", "PRESETS", "generate"]
