"""litematch-sdk: LiteMatch stereo matching (Khan et al.) as an inference SDK."""
from __future__ import annotations

__version__ = "0.1.0"
