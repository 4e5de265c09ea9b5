"""The bus's own fixed payload layouts in C (``_fastpath.c``); built by setup.py where a compiler is."""

from collections.abc import Callable
from typing import Any

class JointLayout:
    def __init__(
        self,
        template: bytes,
        runs: tuple[tuple[int, int], ...],
        values: tuple[tuple[int, float, float], ...],
        positions_at: int,
        velocities_at: int,
        finger_travel: float,
        value_type: type,
        names: tuple[str, ...] | None,
        decode_fallback: Callable[[bytes], Any],
        encode_fallback: Callable[[Any], bytes],
    ) -> None: ...
    def decode(self, payload: bytes, /) -> Any: ...
    def encode(self, value: Any, /) -> bytes: ...

class ImageLayouts:
    def __init__(
        self,
        layouts: dict[int, Any],
        value_type: type,
        head_of: Callable[..., bytes],
        decode_fallback: Callable[[bytes], Any],
        encode_fallback: Callable[[Any], bytes],
    ) -> None: ...
    def decode(self, payload: bytes, /) -> Any: ...
    def encode(self, value: Any, /) -> bytes: ...
