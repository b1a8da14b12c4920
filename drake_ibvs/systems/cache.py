"""A system's cache entry that does not make its system immortal: the one way the systems
declare cache entries.

Two references pydrake keeps where Python's garbage collector cannot see them would keep a
system, and through Drake's parent links its whole Diagram, alive for the rest of the process: a
``ValueProducer``'s calculation (held from C++; a bound method holds its system), and the
``CacheEntry`` that ``DeclareCacheEntry`` returns (it keeps its system alive; stored on the
system, the two hold each other). Measured with pydrake 1.58, every loop built leaked with its
loggers about 17 kB per sample, and a long sweep in one process grew without bound. So the
calculation holds its system weakly, and the system keeps the entry's index, not the entry. (With pydrake 1.51 any Diagram holding a Python system stays
alive whatever its cache entries do; the sweep's worker recycling, ``basins.SAMPLES_PER_WORKER``,
bounds the memory there.)
"""

import weakref

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import ValueProducer


def declare_cache_entry(system, name: str, model_value, calc, prerequisites_of_calc):
    """``system.DeclareCacheEntry`` of ``name`` whose value starts as ``model_value`` (any Python
    object, cloned for each context) and is computed by ``calc(context, abstract_value)``, a bound
    method of ``system``, held weakly. Returns the entry's ``CacheIndex``: read it through
    ``system.get_cache_entry(index).Eval(context)``, depend on it through
    ``system.cache_entry_ticket(index)``."""
    if getattr(calc, "__self__", None) is not system:
        raise TypeError(f"calc of cache entry {name!r} must be a bound method of its system")
    method = weakref.WeakMethod(calc)

    def weak_calc(context, value):
        return method()(context, value)

    return system.DeclareCacheEntry(
        name,
        ValueProducer(allocate=AbstractValue.Make(model_value).Clone, calc=weak_calc),
        prerequisites_of_calc=prerequisites_of_calc,
    ).cache_index()
