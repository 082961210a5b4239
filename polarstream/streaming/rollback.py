"""All-or-nothing sector steps: a snapshot of the stream's state objects, restored on failure.

The state objects of a stream (context padding, a baseline's memory, the sweep's stateful NMS and
the runtime itself) replace their tensors rather than write into them, except the full-sweep
buffers of the context and the memory, whose rows a sector overwrites. Restoring the attributes
(with copies of their lists, dicts and plain tuples: the state keeps its sequences in these
types, never in subclasses of them) therefore returns every object to where it was; the rows
a failed sector may have written belong to a sector that, after the restore, never arrived, and
are zeroed like any missing sector's before they are read.
"""

from typing import Any, List, Tuple


_PLAIN_CONTAINERS = frozenset((list, dict, tuple))


def _copied(value: Any) -> Any:
    """``value`` with its lists, dicts and plain tuples copied (recursively); everything else
    (tensors, named tuples, other objects) is shared. Runs on every sector, so it tests exact
    types and does not visit the elements that are no container."""
    kind = type(value)
    if kind is list:
        if _PLAIN_CONTAINERS.isdisjoint(map(type, value)):  # flat: one copy, no loop in Python
            return list(value)
        return [_copied(v) if type(v) in _PLAIN_CONTAINERS else v for v in value]
    if kind is dict:  # one C-level copy, then only the (few) containers replaced
        out = value.copy()
        for key, item in value.items():
            if type(item) in _PLAIN_CONTAINERS:
                out[key] = _copied(item)
        return out
    if kind is tuple:
        if _PLAIN_CONTAINERS.isdisjoint(map(type, value)):
            return value  # a flat tuple cannot change
        return tuple(_copied(v) if type(v) in _PLAIN_CONTAINERS else v for v in value)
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
