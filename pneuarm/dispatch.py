"""Compiled generic functions: one name in compiled code, one implementation per record type.

The compiled loop (pneuarm.sim.compiled) calls a controller's step, a plant's kernel or its
control state without knowing whose: it calls a generic function on the record the
controller or plant handed it, and numba picks the implementation registered for that
record's type while it compiles (a ``numba.extending.intrinsic``: no indirection at run time,
no function object in the signature, so the runner stays cacheable on disk)::

    compiled_step = generic("compiled_step", ("data", "y", "row"))

    class GainData(NamedTuple):      # a record: a NamedTuple of arrays and scalars, or a
        gains: np.ndarray            # numba structref type
        state: np.ndarray

    @compiled_step.register(GainData)
    @njit(cache=True)
    def gain_step(data, y, row): ...

A record type is a ``typing.NamedTuple`` class or a ``numba.types.StructRef`` subclass (for
a structref, registration is by its numba type class). ``is_external`` tells whether an
implementation lives outside pneuarm: the compiled loop does not cache runners that call
such code on disk (numba's cache does not see edits of the files it calls into).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from numba.core import types
from numba.extending import intrinsic


def compiled_entry(fn, args: Sequence) -> Callable | None:
    """The entry point of the njit function ``fn``'s compilation for the types of ``args``
    (None: not compiled for them, or ``fn`` is no numba dispatcher): a call from Python that
    skips numba's dispatch, which types every argument on every call (~3.5 us for a plant's 41
    actuator constants, ~30 us for the compiled loop's records). Every call must pass arguments
    of these types."""
    if not hasattr(fn, "overloads"):
        return None
    compiled = fn.overloads.get(tuple(fn.typeof_pyval(a) for a in args))
    return None if compiled is None else compiled.entry_point


def entry_point(fn, *args) -> Callable:
    """``compiled_entry`` of ``fn`` for the types of ``args``, compiled for them here (by a call
    on ``args``: their values must be safe to step)."""
    fn(*args)
    return compiled_entry(fn, args)


class DirectCall:
    """``fn(*args)`` for a Python caller, through the entry point of the last call's argument
    types (``compiled_entry``) while the record arguments (at ``records``) are the last call's
    objects: a record's object fixes its type; the other arguments must keep theirs (arrays of
    one dtype, dimension and layout; floats; ints). A record replaced (a plant's kernel grown
    by the hand) goes through numba's dispatch once more.

    Parameters
    ----------
    fn : an njit function.
    records : the positions of its record arguments.
    """

    def __init__(self, fn, records: Sequence[int]) -> None:
        self.fn, self.records = fn, tuple(records)
        self._last: tuple = ()  # (position, the last call's object) per record
        self._entry: Callable | None = None

    def __call__(self, *args):
        entry = self._entry
        if entry is not None:
            for k, record in self._last:  # (a plain loop: a generator costs ~1 us a call)
                if args[k] is not record:
                    break
            else:
                return entry(*args)
        out = self.fn(*args)
        self._entry = compiled_entry(self.fn, args)
        self._last = tuple((k, args[k]) for k in self.records)
        return out


def generic(name: str, args: Sequence[str]) -> Callable:
    """A compiled function dispatched on the type of its first argument: a numba intrinsic
    (what compiled code calls; Python cannot) carrying ``register``, ``implementation`` and ``is_external``
    (``Generic``'s methods).

    Parameters
    ----------
    name : the function's name (in errors).
    args : the argument names; every implementation takes the same arguments.
    """
    g = Generic(name, args)
    stub = g.stub
    stub.register, stub.implementation, stub.is_external = g.register, g.implementation, g.is_external
    return stub


class Generic:
    """The registry behind ``generic``: the implementations by record type, and the
    intrinsic stub that picks one while numba compiles."""

    def __init__(self, name: str, args: Sequence[str]) -> None:
        self.name, self.args = name, tuple(args)
        self._impls: dict[type, Callable] = {}
        params = ", ".join(self.args)
        # the stub: a numba intrinsic with the generic's own signature, whose call compiles to
        # a direct call of the implementation (no wrapper function: a wrapper is a library of
        # its own, which LLVM optimises and emits with the implementation's whole call tree
        # again, about 2 s of a cold compile per record type)
        ns: dict = {"call": self._call}
        exec(f"def {name}(typingctx, {params}):\n    return call(typingctx, {params})", ns)
        self.stub = intrinsic(ns[name])
        self.stub.__doc__ = f"Generic compiled function {name}({params}) (pneuarm.dispatch)."

    def register(self, record_type: type) -> Callable[[Callable], Callable]:
        """Decorator: ``fn`` (an ``@njit`` function of ``args``) implements this function for
        records of ``record_type``."""
        if not isinstance(record_type, type):
            raise TypeError(f"{self.name}.register: record_type = {record_type!r}: must be a "
                            "NamedTuple class or a numba StructRef type class")

        def deco(fn: Callable) -> Callable:
            if not hasattr(fn, "py_func"):
                raise TypeError(f"{self.name}.register({record_type.__name__}): {fn!r} is not "
                                "an @njit function")
            if record_type in self._impls and self._impls[record_type] is not fn:
                raise ValueError(f"{self.name}: {record_type.__name__} registered twice")
            self._impls[record_type] = fn
            return fn

        return deco

    def implementation(self, record) -> Callable | None:
        """The implementation for a Python-side ``record`` (an instance), or None."""
        for key, fn in self._impls.items():
            if isinstance(record, key) or getattr(record, "_numba_type_", None).__class__ is key:
                return fn
        return None

    def is_external(self, record) -> bool:
        """Whether the implementation for ``record`` is defined outside pneuarm."""
        fn = self.implementation(record)
        return fn is not None and not fn.py_func.__module__.startswith("pneuarm.")

    def _lookup(self, numba_type: types.Type) -> Callable | None:
        for key, fn in self._impls.items():
            if isinstance(numba_type, types.BaseNamedTuple) and numba_type.instance_class is key:
                return fn
            if issubclass(key, types.Type) and isinstance(numba_type, key):
                return fn
        return None

    def _call(self, typingctx, record, *rest):
        """The intrinsic's typing: the implementation for ``record``'s type compiled for
        these argument types (None: numba reports "no implementation" with the types), and
        the code that calls it."""
        fn = self._lookup(record)
        if fn is None:
            return None
        fn_type = typingctx.resolve_value_type(fn)
        sig = fn_type.get_call_type(typingctx, (record, *rest), {})

        def codegen(context, builder, signature, args):
            return context.get_function(fn_type, sig)(builder, args)

        return sig, codegen
