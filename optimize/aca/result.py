"""The result of an optimiser: a dict whose keys are also attributes, as scipy's ``OptimizeResult``.

Our own class rather than scipy's: importing ``scipy.optimize`` costs about half a second, paid by
every command, every worker process and every study that only needs a result object. The
behaviour kept is the one callers use: ``res.x``, ``res.fun``, ``res["nfev"]``, attribute
assignment and deletion, ``AttributeError`` for a missing field, ``dir()`` listing the fields,
and pickling (results cross process boundaries). A caller that needs scipy's own type has it with
``scipy.optimize.OptimizeResult(res)``.
"""
from __future__ import annotations

from typing import Any

# the fields shown first, in this order, by repr (scipy's order for the fields we have)
_FIRST = ("message", "success", "status", "stop_reasons", "fun", "x", "nit", "nfev")


class OptimizeResult(dict):
    """x, fun, nfev, nit, message, success, status, stop_reasons and an optimiser's own fields."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError as error:
            raise AttributeError(name) from error

    __setattr__ = dict.__setitem__
    __delattr__ = dict.__delitem__

    def __dir__(self) -> list[str]:
        return list(self.keys())

    def __repr__(self) -> str:
        if not self:
            return f"{type(self).__name__}()"
        keys = [k for k in _FIRST if k in self] + [k for k in self if k not in _FIRST]
        width = max(len(str(k)) for k in keys)
        lines = []
        for k in keys:
            text = repr(self[k]).replace("\n", "\n" + " " * (width + 2))
            lines.append(f"{str(k):>{width}}: {text}")
        return "\n".join(lines)
