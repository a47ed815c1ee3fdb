"""What preparing a frame builds that the next frames may reuse (:class:`FrameStore`): macrocell
grids, data ranges, precomputed gradients, a scene's one-box test, pre-integration tables. A
store belongs to the object that prepares frames (the ``dvr`` integrator: each scene, and each
brick resident on a worker, keeps its own) and goes with it."""
from __future__ import annotations

import drjit as dr


class FrameStore:
    """Entries by kind (a name) and key, each kind holding at most ``capacity`` entries (the
    least recently used goes first; :attr:`CAPACITY` names the kinds that hold fewer).

    A key is a tuple of what the entry depends on: plain values, objects that hash by identity
    (Mitsuba's objects, a compiled transfer function: the key holds them, so none can be freed
    and its identity reused while cached) and Dr.Jit variable indices, whose arrays the entry
    holds (``hold``) for the same reason. New data is a new variable: it misses, and is built.

    Worked example: ``store.get("ranges", (medium, tensor.array.index), build, hold=(tensor,))``
    builds once; the same medium and data give the same object back, new data a new one."""

    #: Entries per kind where fewer than :attr:`capacity` are kept (large ones).
    CAPACITY = {"gradients": 4}

    def __init__(self, capacity: int = 8):
        self.capacity = int(capacity)
        self._kinds: dict = {}

    def get(self, kind: str, key: tuple, build, hold=()):
        """The entry of ``kind`` at ``key``, built by ``build()`` where there is none; ``hold``:
        the Dr.Jit arrays whose variable indices the key names (held as new arrays of the same
        variables: a traversed parameter is a view that an update overwrites in place)."""
        entries = self._kinds.setdefault(kind, {})
        entry = entries.pop(key, None)
        if entry is None:
            limit = self.CAPACITY.get(kind, self.capacity)
            while len(entries) >= limit:
                entries.pop(next(iter(entries)))
            entry = (tuple(type(x)(x) if dr.is_array_v(x) else x for x in hold), build())
        entries[key] = entry                      # the most recently used last
        return entry[1]

    def entries(self, kind: str) -> list:
        """The entries of ``kind``, the least recently used first."""
        return [entry[1] for entry in self._kinds.get(kind, {}).values()]

    def clear(self):
        """Drop every entry (a large volume's grids and gradients with them)."""
        self._kinds.clear()
