"""All-or-nothing sector steps: a snapshot of the stream's state objects, restored on failure.

The state objects of a stream (context padding, a baseline's memory, the sweep's stateful NMS and
the runtime itself) replace their tensors rather than write into them, except the full-sweep
buffers of the context and the memory, whose rows a sector overwrites. Restoring the attributes
(with copies of their lists and dicts) therefore returns every object to where it was; the rows
a failed sector may have written belong to a sector that, after the restore, never arrived, and
are zeroed like any missing sector's before they are read.
"""

from typing import Any, List, Tuple


def _copied(value: Any) -> Any:
    """``value`` with its lists, tuples and dicts copied (recursively); tensors are shared."""
    if isinstance(value, list):
        return [_copied(v) for v in value]
    if isinstance(value, dict):
        return {k: _copied(v) for k, v in value.items()}
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(_copied(v) for v in value)
    return value


class StateSnapshot:
    """The attributes of ``objects`` (None entries are skipped) as they are now."""

    def __init__(self, *objects: Any):
        self._saved: List[Tuple[Any, dict]] = [(o, _copied(vars(o))) for o in objects
                                               if o is not None]

    def restore(self) -> None:
        """Puts every object's attributes back as they were at the snapshot."""
        for obj, attributes in self._saved:
            vars(obj).clear()
            vars(obj).update(_copied(attributes))
