"""A python-control interconnection whose static signals are computed in one ordered pass.

:class:`control.InterconnectedSystem` finds the signals of its static
blocks (controller, saturation) by repeating a pass over all blocks until
no input changes: for the plant -> controller -> saturation -> plant loop of
:func:`~lti_microbots.engine.simulation.closed_loop_system` that is four
passes, twelve block evaluations per right-hand side. When the blocks are
listed so that every block's inputs come from blocks earlier in the list
(or from external inputs), except inputs of blocks whose outputs do not
depend on their inputs (a plant whose output is its state), one pass in
list order gives the same signals. :func:`ordered_interconnect` builds
``control.interconnect``'s system and checks that condition; the result is
an :class:`OrderedInterconnection`, equal in every signal to the plain
interconnection (tests/test_blocks.py), at a third of its cost per call.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OrderedInterconnection", "ordered_interconnect"]  # noqa: F822 (PEP 562 below)


def _control():
    import control

    return control


def _make_class():
    control = _control()

    class OrderedInterconnection(control.InterconnectedSystem):
        """An interconnection whose static signals follow from one pass in block order.

        Built by :func:`ordered_interconnect`, which checks the order; every
        other behaviour is python-control's.
        """

        def _compute_static_io(self, t, x, u):
            noutputs = self._noutputs
            external = self.input_map @ u
            ulist = external.copy()
            ylist = np.zeros(noutputs + ulist.size)
            y = ylist[:noutputs]
            for sys, xs, ins, outs, src in self._plan:
                if src is not None:  # a one-to-one routing: a gather; else the map's rows
                    ulist[ins] = (y[src] if isinstance(src, list) else src @ y) + external[ins]
                ylist[outs] = sys._out(t, x[xs], ulist[ins])
            ulist = self.connect_map @ y + external  # and the inputs of the blocks with states
            ylist[noutputs:] = ulist
            return ulist, ylist

    return OrderedInterconnection


_CLASS = None


def __getattr__(name):  # PEP 562: the class exists once python-control is imported
    if name == "OrderedInterconnection":
        return _ordered_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _ordered_class():
    global _CLASS
    if _CLASS is None:
        _CLASS = _make_class()
    return _CLASS


def _routing(rows: np.ndarray):
    """None (no internal input), a list of source outputs (each input one output, weight 1;
    inputs with no source read output 0 times nothing: they keep the map), or the rows."""
    if not np.any(rows):
        return None
    if np.all((rows == 0) | (rows == 1)) and np.all(rows.sum(axis=1) == 1):
        return [int(np.flatnonzero(r)[0]) for r in rows]
    return rows


def ordered_interconnect(syslist, *, no_feedthrough=(), **kwargs):
    """``control.interconnect(syslist, **kwargs)``, its static signals found in one pass.

    Parameters
    ----------
    syslist : sequence of control.InputOutputSystem
        The blocks, each after the blocks its inputs come from.
    no_feedthrough : sequence of str, optional
        Names of blocks whose outputs do not depend on their inputs (a
        plant whose output is its state): their inputs may come from later
        blocks.
    **kwargs
        Passed to :func:`control.interconnect` (``inputs``, ``outputs``,
        ``name``, ...).

    Returns
    -------
    OrderedInterconnection
        The interconnection (a :class:`control.InterconnectedSystem`).

    Raises
    ------
    ValueError
        An input of a block with feedthrough comes from the same or a later
        block (the order does not resolve the signals in one pass).
    """
    control = _control()
    loop = control.interconnect(list(syslist), **kwargs)
    slices, xs, ins, outs = [], 0, 0, 0
    out_owner = []
    for k, sys in enumerate(loop.syslist):
        slices.append((slice(xs, xs + sys.nstates), slice(ins, ins + sys.ninputs),
                       slice(outs, outs + sys.noutputs)))
        out_owner += [k] * sys.noutputs
        xs, ins, outs = xs + sys.nstates, ins + sys.ninputs, outs + sys.noutputs
    out_owner = np.array(out_owner, int)
    for k, (sys, (_, i, _)) in enumerate(zip(loop.syslist, slices, strict=True)):
        if sys.name in no_feedthrough:
            continue
        sources = out_owner[np.flatnonzero(np.any(loop.connect_map[i] != 0, axis=0))]
        if np.any(sources >= k):
            raise ValueError(f"block {sys.name!r} takes an input from a block listed at or "
                             "after it: reorder the blocks (or name it in no_feedthrough)")
    loop.__class__ = _ordered_class()  # same state, one method faster
    loop._slices = slices
    # rows of the connection map per block (None: no internal input, nothing to route)
    rows = [_routing(loop.connect_map[i]) for _, i, _ in slices]
    loop._plan = [(sys, xs, i, o, r) for sys, (xs, i, o), r in zip(loop.syslist, slices, rows,
                                                                     strict=True)]
    loop._noutputs = loop.connect_map.shape[1]
    return loop
