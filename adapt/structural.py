"""Structural edits: insert, remove and swap mechanism units (harness/mechanisms), and tune the
parameters of the units a lineage inserted.

Every edit is exact text edits (old -> new, each once, in order: adapt.edit_space.apply_edits), so
a child is one standalone revision file (its id the digest of its source). The first insertion
renames the base harness's ``reset``/``step`` to ``_base_reset``/``_base_step`` and puts the
composition block (harness/mechanisms/core.py) before them; each unit's class goes in between
``# ---- unit NAME ----`` markers and its instance, with its parameters, on one line of ``UNITS``.
A removed unit stays as ``_Removed(...)``: a probe that changes nothing and logs
``removed:NAME`` where the unit would have acted, so the attribution gate still has a u. A swap
replaces one inserted unit by another of its family. Units whose NEEDS the world does not offer,
or that edit a plan the base harness does not keep, are not offered.
"""

from __future__ import annotations

import ast
import re

from harness.mechanisms import UNITS, core_source, unit_source

_INT_STEPS, _FLOAT_FACTORS = (-2, -1, 1, 2), (0.5, 1.5)
_END = ")  # end of UNITS\n"
_ENTRY = re.compile(r"^    (_Removed\()?(\w+)\((.*?)\)\)?,  # (removed )?unit ([\w.]+)\n$")


def _class_name(name: str) -> str:
    return UNITS[name].__name__


def _entry(name: str, params: dict, removed: bool = False) -> str:
    args = ", ".join(f"{k}={v!r}" for k, v in params.items())
    inst = f"{_class_name(name)}({args})"
    return f"    _Removed({inst}),  # removed unit {name}\n" if removed else f"    {inst},  # unit {name}\n"


def _block(name: str) -> str:
    return f"# ---- unit {name} ----\n{_strip_imports(unit_source(name))}\n# ---- end unit {name} ----\n\n"


def _strip_imports(src: str) -> str:
    return "".join(l for l in src.splitlines(keepends=True) if not l.startswith(("from harness.mechanisms", "import ")))


def composed(source: str) -> bool:
    return "\nUNITS = (\n" in source and _END in source


def units_in(source: str) -> list[dict]:
    """The units a composed revision lists: name, params, removed, and their UNITS line."""
    out = []
    if not composed(source):
        return out
    body = source.split("\nUNITS = (\n", 1)[1].split(_END, 1)[0]
    for line in body.splitlines(keepends=True):
        m = _ENTRY.match(line)
        if m and m.group(5) in UNITS:
            call = ast.parse(f"f({m.group(3)})", mode="eval").body
            params = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
            out.append({"name": m.group(5), "params": params, "removed": bool(m.group(1)), "line": line})
    return out


def _base_fields(source: str) -> set:
    tree = ast.parse(source)
    cls = next((n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "State"), None)
    return {n.target.id for n in (cls.body if cls else []) if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)}


def _compose_edits(source: str, first_unit: str, params: dict) -> list:
    tree = ast.parse(source)
    funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    lines = source.splitlines(keepends=True)
    step, reset = lines[funcs["step"].lineno - 1], lines[funcs["reset"].lineno - 1]
    block = (core_source() + "\n\n" + _block(first_unit) + "UNITS = (\n" + _entry(first_unit, params) + _END + "\n\n")
    return [(step, step.replace("def step(", "def _base_step(", 1)),
            (reset, block + reset.replace("def reset(", "def _base_reset(", 1))]


def _edit(name, family, tag, edits, hypothesis, effect, step=1):
    from adapt.edit_space import Edit
    return Edit(name=name, mechanism=family, tag=tag[:64], changes=(), direction=((family, "unit"),),
                edits=tuple(edits), predicted_effect=effect, hypothesis=hypothesis, step=step)


def insert(source: str, name: str, params: dict | None = None):
    cls = UNITS[name]
    params = dict(cls.PARAMS if params is None else params)
    if composed(source):
        edits = [("\nUNITS = (\n", "\n" + _block(name) + "UNITS = (\n"), (_END, _entry(name, params) + _END)]
    else:
        edits = _compose_edits(source, name, params)
    doc = " ".join((cls.__doc__ or "").split())
    return _edit(f"+{name}", cls.FAMILY, name, edits, f"insert the {cls.FAMILY} unit {name}: {doc}",
                 f"the {cls.FAMILY} mechanism gains a behaviour wherever '{name}' is logged")


def remove(source: str, unit: dict):
    name, cls = unit["name"], UNITS[unit["name"]]
    return _edit(f"-{name}", cls.FAMILY, f"removed:{name}",
                 [(unit["line"], _entry(name, unit["params"], removed=True))],
                 f"remove the {cls.FAMILY} unit {name}: its behaviour does not help",
                 f"the {cls.FAMILY} mechanism no longer acts where 'removed:{name}' is logged")


def swap(source: str, unit: dict, other: str):
    a, cls = unit["name"], UNITS[other]
    block = _block(a)
    edits = [(block, _block(other)), (unit["line"], _entry(other, dict(cls.PARAMS)))]
    return _edit(f"{a}->{other}", cls.FAMILY, other, edits,
                 f"another {cls.FAMILY} behaviour: {other} in place of {a}",
                 f"the {cls.FAMILY} mechanism acts another way wherever '{other}' is logged")


def _values(cls, key, value):
    if isinstance(value, str):
        return [c for c in getattr(cls, "CHOICES", {}).get(key, ()) if c != value]
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return sorted({max(1, value + d) for d in _INT_STEPS} - {value})
    if isinstance(value, float):
        return [round(value * f, 6) for f in _FLOAT_FACTORS]
    return []


def tune(source: str, unit: dict) -> list:
    name, cls, out = unit["name"], UNITS[unit["name"]], []
    for key, value in unit["params"].items():
        for new in _values(cls, key, value):
            line = _entry(name, {**unit["params"], key: new})
            out.append(_edit(f"{name}.{key}={new!r}", cls.FAMILY, name, [(unit["line"], line)],
                             f"the {cls.FAMILY} unit {name} with {key} {value!r} -> {new!r}",
                             f"'{name}' acts at other boundaries ({key} {value!r} -> {new!r})",
                             step=abs(new - value) if isinstance(value, int) and not isinstance(value, bool) else 1))
    return out


def edits(source: str, offers=None) -> list:
    """Every structural edit of this revision: insert each unit it lacks (by family, then name),
    remove, swap within the family, or tune each unit it lists. ``offers``: what the world gives
    (proprioception / feedback keys, cameras); None: every unit (those missing a key stay inert)."""
    tree = ast.parse(source)
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    if not ({"reset", "step"} <= names):
        return []
    plan = {"goals", "index"} <= _base_fields(source)
    present = units_in(source)
    have = {u["name"] for u in present}
    ok = [n for n, c in UNITS.items() if (plan or not c.PLAN)
          and (offers is None or set(c.NEEDS) <= set(offers))]
    out = [insert(source, n) for n in ok if n not in have]
    for u in present:
        if u["removed"]:
            continue
        out.append(remove(source, u))
        out += [swap(source, u, n) for n in ok if n not in have and UNITS[n].FAMILY == UNITS[u["name"]].FAMILY]
        out += tune(source, u)
    return out
