"""`CompileTimer`: the seconds JAX spends tracing, lowering and compiling while a block runs.

Fits compile their solves on first use (or read them from JAX's persistent compilation cache), which on a
small machine can take as long as the fit itself; reports give it separately. JAX records those durations as
`jax.monitoring` events; the timer listens to them while it is active (nested and concurrent timers each
count every event once).
"""

import time

import jax.monitoring

__all__ = ["COMPILE_EVENTS", "CompileTimer"]

COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
"""The `jax.monitoring` duration events counted as compile time."""


class CompileTimer:
    """`with CompileTimer() as timer: ...`; then `timer.seconds` (compile time inside the block) and
    `timer.elapsed` (wall time of the block).

    **Arguments:** `events`, the `jax.monitoring` duration events to add up (default `COMPILE_EVENTS`).
    """

    def __init__(self, events: tuple[str, ...] = COMPILE_EVENTS):
        self.events = frozenset(events)
        self.seconds = 0.0
        self.elapsed = 0.0
        self._start = None

    def _listen(self, event: str, duration: float, **_) -> None:
        if event in self.events:
            self.seconds += float(duration)

    def __enter__(self) -> "CompileTimer":
        self._start = time.perf_counter()
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc) -> bool:
        jax.monitoring.unregister_event_duration_listener(self._listen)
        self.elapsed = time.perf_counter() - self._start
        return False
