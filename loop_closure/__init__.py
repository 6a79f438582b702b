"""loop_closure: place recognition (a library). Speaks numpy: descriptor arrays, positions, images, K.

Never imports ``slam``, ``frontend`` or ``backend``.
"""

from loop_closure.base import PlaceMatch, PlaceRecognizer, QueryWindow

__all__ = ["PlaceMatch", "PlaceRecognizer", "QueryWindow"]
