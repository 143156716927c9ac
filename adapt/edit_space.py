"""The revision space, generated from a harness revision's own source, not written by hand.

``space(source)`` parses the harness (ast) and enumerates edits of its mechanisms:

- every exposed parameter of its ``Params`` dataclass over a range around its value (ints: -2..+3
  steps, clamped at 1 or at the Handoff's own bounds; floats: x0.5, x0.75, x1.5, x2; bools, the
  mechanism switches: flipped; strings, a mechanism's behaviour: swapped for each other behaviour
  the harness's module-level ``ALTERNATIVES`` dict lists for it, direction "alternative");
- pairwise combinations of the one-step edits of two different parameters;
- structural edits (adapt.structural): insert, remove or swap a mechanism unit of the library
  (harness/mechanisms), or tune a parameter of a unit the lineage inserted.

Nothing here knows a failure mode or a stand-in: neutral and harmful edits are in the space as
much as useful ones, and the analysis ranks them (adapt.ranking).

Each edit is exact text edits (old -> new, ``old`` occurring exactly once, applied in order): the
new default on the parameter's line, marked ``(was V)`` so that a later revision of a descendant
leaves that parameter alone, and a *probe* before every statement of ``step`` whose outcome reads
the parameter (directly or through a helper): it logs the edit's tag in ``Handoff.mechanisms``
wherever the parent's value would have decided differently. So the attribution gate's u is the
first boundary at which the edit made a difference, and v (earlier divergence) is measured, not
assumed. The tag is ``<mechanism>:<parameter>``, the mechanism being the one whose code reads the
parameter: named by the harness docstring's mechanism list when it names the option, else by the
mechanism names the surrounding branch logs (the frames the reasoner or VLA sees: context).
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from itertools import combinations

# Handoff.vla_frames must lie in 1..8 (harness/api.py); counts below 1 switch a mechanism off,
# which the bool switches already do
_BOUNDS = {"vla_frames": (1, 8)}
_INT_STEPS = (-2, -1, 1, 2, 3)
_FLOAT_FACTORS = (0.5, 0.75, 1.5, 2.0)
_HOW = {"changed": "differently", "alternative": "another way"}
_WAS = re.compile(r"\(was [^)]*\)\s*$")


@dataclass(frozen=True)
class Param:
    name: str
    value: object
    line: str  # its source line, newline included
    mechanism: str
    sense: int  # +1: raising it makes its mechanism act more; -1: less; 0: not derivable
    sites: tuple  # ((anchor line, indent, guard, unit ast dump) ...) for the probes
    edited: bool  # already changed in this lineage ("(was V)" on its line)
    alternatives: tuple = ()  # a string parameter's behaviours (the harness's ALTERNATIVES)


@dataclass(frozen=True)
class Edit:
    name: str  # "confirm_boundaries=2", "recover=False", "a=1+b=2"
    mechanism: str  # the mechanism touched ("progress", or "progress+recover" for a pair)
    tag: str  # what the probes log in Handoff.mechanisms
    changes: tuple  # ((param, old value, new value), ...)
    direction: tuple  # ((mechanism, "more" | "less" | "changed"), ...)
    edits: tuple  # ((old, new), ...)
    predicted_effect: str
    hypothesis: str
    step: int  # size of the change: 1 for a one-step edit, larger further out; pairs add up

    def as_hypothesis(self) -> dict:
        return {"mechanism": self.mechanism, "tag": self.tag, "hypothesis": self.hypothesis,
                "expected_effect": self.predicted_effect,
                "indicator": f"'{self.tag}' logged where the parent's value would have decided otherwise",
                "falsifier": "no change in success on the instances where the tag is logged first"}


def apply_edits(source: str, edits) -> str:
    """c' = c + delta: every edit's old text must occur exactly once; raises ValueError otherwise."""
    for k, (old, new) in enumerate(edits):
        n = source.count(old)
        if n != 1:
            raise ValueError(f"edit {k} does not apply exactly once (found {n} times): {old[:60]!r}")
        source = source.replace(old, new)
    return source


# ---- reading the harness ---------------------------------------------------------------------

def _docstring_mechanisms(tree: ast.Module) -> dict:
    """option name -> mechanism, from the module docstring's "- name  ("option"): ..." list."""
    doc, out, current = ast.get_docstring(tree) or "", {}, None
    for line in doc.splitlines():
        m = re.match(r"^- (\w[\w ]*?)\s{2,}", line)
        if m:
            current = m.group(1).strip().replace(" ", "_")
        elif not line.startswith(" "):
            current = None
        if current:
            for opt in re.findall(r'\("(\w+)"', line):
                out[opt] = current
    return out


def _param_reads(node, fields) -> list:
    """(attribute node, name) for p.X / params.X / s.params.X reads of a Params field."""
    out = []
    for n in ast.walk(node):
        if isinstance(n, ast.Attribute) and n.attr in fields and isinstance(n.ctx, ast.Load):
            v = n.value
            if (isinstance(v, ast.Name) and v.id in ("p", "params")) or (isinstance(v, ast.Attribute) and v.attr == "params"):
                out.append((n, n.attr))
    return out


def _appended(nodes) -> list:
    """Mechanism names a block logs: mechanisms.append("x") or .append("x" if c else "y")."""
    out = []
    for top in nodes:
        for n in ast.walk(top):
            if (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "append"
                    and isinstance(n.func.value, ast.Name) and n.func.value.id == "mechanisms" and n.args):
                for c in ast.walk(n.args[0]):
                    if isinstance(c, ast.Constant) and isinstance(c.value, str):
                        out.append(c.value)
    return out


def _sense_of(read, parents) -> int:
    """+1 when raising the read value makes the enclosing test true more often (or, for a quantity
    such as frames shown, gives more of it), -1 less, 0 not derivable."""
    node, sign = read, 1
    while node in parents:
        par = parents[node]
        if isinstance(par, ast.Compare):
            if len(par.ops) != 1 or (par.left is not node and par.comparators[0] is not node):
                return 0
            right, op = par.comparators[0] is node, par.ops[0]
            up = isinstance(op, (ast.Lt, ast.LtE)) if right else isinstance(op, (ast.Gt, ast.GtE))
            down = isinstance(op, (ast.Gt, ast.GtE)) if right else isinstance(op, (ast.Lt, ast.LtE))
            return sign * (1 if up else -1 if down else 0)
        if isinstance(par, ast.UnaryOp) and isinstance(par.op, ast.Not):
            sign = -sign
        elif isinstance(par, (ast.stmt, ast.keyword)):
            return sign
        elif isinstance(par, (ast.BinOp, ast.Call, ast.Subscript)):
            return 0
        node = par
    return sign


def _parent_map(tree) -> dict:
    return {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}


class _Harness:
    def __init__(self, source: str):
        self.source, self.tree = source, ast.parse(source)
        self.lines = source.splitlines(keepends=True)
        self.parents = _parent_map(self.tree)
        self.options = _docstring_mechanisms(self.tree)
        funcs = {n.name: n for n in self.tree.body if isinstance(n, ast.FunctionDef)}
        if "step" not in funcs:
            raise ValueError("the harness has no step(): not a harness revision")
        # a revision composed of mechanism units (adapt.structural) keeps its own step as _base_step
        self.step = funcs.get("_base_step", funcs["step"])
        cls = next((n for n in self.tree.body if isinstance(n, ast.ClassDef) and n.name == "Params"), None)
        if cls is None:
            raise ValueError("the harness exposes no Params dataclass: nothing to generate edits from")
        self.alternatives = {}
        for n in self.tree.body:
            if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "ALTERNATIVES" for t in n.targets):
                self.alternatives = {k: tuple(v) for k, v in ast.literal_eval(n.value).items()}
        self.fields = {}
        for n in cls.body:
            if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name) and isinstance(n.value, ast.Constant):
                self.fields[n.target.id] = (n.value.value, self.lines[n.lineno - 1])
        self.helpers = {name: {a for _, a in _param_reads(f, self.fields)} for name, f in funcs.items()
                        if name not in ("step", "reset", "_base_step", "_base_reset")}
        init = [n for n in ast.walk(self.step) if isinstance(n, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "mechanisms" for tgt in n.targets for t in ast.walk(tgt))]
        self.mech_line = min((n.lineno for n in init), default=10 ** 9)
        self.mech_names = set(_appended([self.step]))

    def group(self, tag: str) -> str:
        """The mechanism a logged name belongs to: recover_end -> recover, no_buffer_reset -> context."""
        base = tag[3:] if tag.startswith("no_") else tag
        if base in self.options:
            return self.options[base]
        for m in sorted(set(self.options.values()) | self.mech_names, key=len):
            if base != m and base.startswith(m):
                return self.group(m)
        return base

    def _stmt(self, node):
        while not isinstance(node, ast.stmt):
            node = self.parents[node]
        return node

    _PURE = {"bool", "len", "int", "float", "min", "max", "abs", "any", "all"}

    def _pure(self, expr) -> bool:
        """No calls but to the harness's own helpers and a few builtins: safe to evaluate twice."""
        return all(isinstance(n.func, ast.Name) and (n.func.id in self.helpers or n.func.id in self._PURE)
                   for n in ast.walk(expr) if isinstance(n, ast.Call))

    def _unit(self, read, stmt):
        """The expression a probe compares: the statement's whole test or value when it is pure, else
        the innermost comparison around the read, else the read itself."""
        whole = stmt.test if isinstance(stmt, (ast.If, ast.While)) else \
            stmt.value if isinstance(stmt, (ast.Assign, ast.AugAssign)) else None
        if whole is not None and self._pure(whole):
            return whole
        n = read
        while n in self.parents and not isinstance(self.parents[n], ast.stmt):
            n = self.parents[n]
            if isinstance(n, ast.Compare) and self._pure(n):
                return n
        return read

    def _branch_tags(self, stmt, inside):
        """Names logged by the branch that ``inside`` decides (an If test) or sits in."""
        if isinstance(stmt, ast.If) and inside is stmt.test:
            tags = _appended(stmt.body) or _appended(stmt.orelse)
            if tags:
                return tags
        node = stmt
        while node in self.parents and node is not self.step:
            par = self.parents[node]
            for block in ("body", "orelse", "handlers"):
                if node in getattr(par, block, []) and isinstance(par, (ast.If, ast.For, ast.While)):
                    tags = _appended(getattr(par, block))
                    if tags:
                        return tags
            node = par
        return []

    def _keyword(self, node):
        while node in self.parents and not isinstance(node, ast.stmt):
            par = self.parents[node]
            if isinstance(par, ast.keyword) and par.arg and "frames" in par.arg:
                return par.arg
            node = par
        return None

    def _anchor(self, stmt):
        """(anchor line, indent, guard) for a probe before ``stmt``, or None when there is no place."""
        guard = []
        while isinstance(stmt, ast.If) and self.lines[stmt.lineno - 1].lstrip().startswith("elif"):
            head = self.parents[stmt]  # an elif runs only when the earlier tests were false
            if any(isinstance(n, ast.Call) for n in ast.walk(head.test)):
                return None
            guard.insert(0, f"not ({ast.unparse(head.test)})")
            stmt = head
        line = self.lines[stmt.lineno - 1]
        if stmt.lineno <= self.mech_line or self.source.count(line) != 1:
            return None
        return line, line[: len(line) - len(line.lstrip())], " and ".join(guard)

    def params(self) -> list[Param]:
        sites = {k: [] for k in self.fields}  # name -> [(stmt, unit, tag list, keyword, sense)]
        for node in ast.walk(self.step):
            reads = _param_reads(node, self.fields) if isinstance(node, ast.Attribute) else []
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in self.helpers:
                reads = [(node, a) for a in sorted(self.helpers[node.func.id])]
            for read, name in reads:
                if read is not node:
                    continue
                stmt = self._stmt(read)
                unit = self._unit(read, stmt)
                inside = read
                while inside in self.parents and self.parents[inside] is not stmt:
                    inside = self.parents[inside]
                sense = _sense_of(read, self.parents) if read is node and isinstance(node, ast.Attribute) else 0
                sites[name].append((stmt, unit, self._branch_tags(stmt, inside), self._keyword(read), sense))
        out = []
        for name, (value, line) in self.fields.items():
            ss = sites[name]
            if name in self.options:
                mech = self.options[name]
            elif any(kw for *_, kw, _ in ss):
                mech = "context"  # it decides what the reasoner or the VLA is shown
            else:
                tags = [t for *_, tt, _, _ in ss for t in tt if not t.endswith("_end")] or \
                       [t for *_, tt, _, _ in ss for t in tt]
                mech = self.group(tags[0]) if tags else "other"
            sense = next((s for *_, s in ss if s), 0)
            if sense and not isinstance(value, bool):
                # a threshold read in a branch that ends a mechanism: acting more there is acting less
                tt = next((tt for *_, tt, _, s in ss if s), [])
                if tt and all(t.endswith("_end") for t in tt):
                    sense = -sense
            probes = []
            for stmt, unit, *_ in ss:
                a = self._anchor(stmt)
                if a and all(p[0] != a[0] or p[3] != ast.dump(unit) for p in probes):
                    probes.append((*a, ast.dump(unit), unit))
            out.append(Param(name, value, line, mech, sense, tuple(probes), bool(_WAS.search(line.rstrip("\n"))),
                             self.alternatives.get(name, ())))
        return out


# ---- the edits ---------------------------------------------------------------------------------

class _Counterfactual(ast.NodeTransformer):
    """The parent's version of an expression: p.X -> its old value; helper(s, ...) -> helper(s_cf, ...)."""

    def __init__(self, name, old, fields, helpers):
        self.name, self.old, self.fields, self.helpers = name, old, fields, helpers

    def visit_Attribute(self, node):
        if node.attr == self.name and node.attr in self.fields and _param_reads(node, self.fields):
            return ast.Constant(self.old)
        return self.generic_visit(node)

    def visit_Call(self, node):
        node = self.generic_visit(node)
        if isinstance(node.func, ast.Name) and self.name in self.helpers.get(node.func.id, ()):
            cf = ast.parse(f"_dc.replace(s, params=_dc.replace(s.params, {self.name}={self.old!r}))").body[0].value
            node.args = [cf if isinstance(a, ast.Name) and a.id == "s" else a for a in node.args]
        return node


def _new_values(par: Param) -> list:
    name, value = par.name, par.value
    if isinstance(value, str):
        return [a for a in par.alternatives if a != value]
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        lo, hi = _BOUNDS.get(name, (1, None))
        vals = [value + d for d in _INT_STEPS]
        vals = [max(lo, v) if hi is None else min(hi, max(lo, v)) for v in vals]
        return sorted({v for v in vals if v != value})
    if isinstance(value, float):
        return [round(value * f, 6) for f in _FLOAT_FACTORS]
    return []


def _step_size(value, new) -> int:
    if isinstance(value, (bool, str)):
        return 1
    if isinstance(value, int):
        return abs(new - value)
    return {0.75: 1, 1.5: 1, 0.5: 2, 2.0: 2}.get(round(new / value, 6), 2) if value else 1


def _line_edit(line: str, value, new) -> tuple:
    body = line.rstrip("\n")
    m = re.match(r"^(\s*\w+\s*:\s*[\w.]+\s*=\s*)([^#]*?)(\s*)(#.*)?$", body)
    head, gap, comment = m.group(1), m.group(3), m.group(4)
    note = f"(was {value!r})"
    tail = f"{gap}{comment} {note}" if comment else f"  # {note}"
    return line, f"{head}{new!r}{tail}\n"


def _probe_edits(h: _Harness, par: Param, new, tag: str) -> list:
    out = []
    for anchor, indent, guard, _, unit in par.sites:
        cf = _Counterfactual(par.name, par.value, h.fields, h.helpers).visit(ast.parse(ast.unparse(unit), mode="eval"))
        actual, before = ast.unparse(unit), ast.unparse(ast.fix_missing_locations(cf))
        if actual == before:
            continue
        test = f"({before}) != ({actual})"
        if guard:
            test = f"{guard} and {test}"
        imp = f"{indent}import dataclasses as _dc\n" if "_dc." in before else ""
        probe = f"{imp}{indent}if {test}:  # probe: the parent's {par.name} decides otherwise here\n" \
                f"{indent}    mechanisms.append({tag!r})\n"
        out.append((anchor, probe + anchor))
    return out


def direction_of(par: Param, old, new) -> str:
    """Whether changing the parameter from old to new makes its mechanism act more, less, or
    (where the code does not tell) differently; a swapped behaviour is an "alternative"."""
    if isinstance(par.value, str):
        return "alternative"
    if isinstance(par.value, bool):
        up = (1 if new else -1) * par.sense
    else:
        up = (1 if new > old else -1 if new < old else 0) * par.sense
    return "more" if up > 0 else "less" if up < 0 else "changed"


def _direction(par: Param, new) -> str:
    return direction_of(par, par.value, new)


def _effect(par: Param, new, direction: str) -> str:
    if isinstance(par.value, bool):
        return (f"the {par.name} switch {'on' if new else 'off'}: the {par.mechanism} mechanism "
                f"{'acts' if new else 'no longer acts'} this way wherever the probe logs")
    how = {"more": "acts more often or on less evidence", "less": "acts less often or on more evidence",
           "changed": "decides differently", "alternative": "acts another way"}[direction]
    return f"{par.name} {par.value!r} -> {new!r}: the {par.mechanism} mechanism {how} wherever the probe logs"


def _merge(apply_order: list) -> tuple:
    """Several parameters' text edits as one ordered list that applies to the source in turn."""
    out = []
    for group in apply_order:
        out.extend(group)
    return tuple(out)


def parameters(source: str) -> dict:
    """name -> Param: every exposed parameter with its mechanism, edited or not."""
    return {p.name: p for p in _Harness(source).params()}


def space(source: str, pairs: bool = True, structural: bool = True, offers=None) -> list[Edit]:
    """All edits of this harness revision's mechanisms, singles first (parameter order), then pairs,
    then the structural edits (adapt.structural: insert, remove, swap, tune mechanism units;
    ``offers``, what the world gives, filters the units)."""
    h = _Harness(source)
    if structural:
        from adapt.structural import edits as structural_edits
        return space(source, pairs, structural=False) + structural_edits(source, offers)
    params = [p for p in h.params() if not p.edited]
    singles, one_step = [], []
    for par in params:
        for new in _new_values(par):
            tag = f"{par.mechanism}:{par.name}"
            d = _direction(par, new)
            e = Edit(name=f"{par.name}={new!r}", mechanism=par.mechanism, tag=tag,
                     changes=((par.name, par.value, new),), direction=((par.mechanism, d),),
                     edits=_merge([[_line_edit(par.line, par.value, new)], _probe_edits(h, par, new, tag)]),
                     predicted_effect=_effect(par, new, d),
                     hypothesis=f"the {par.mechanism} mechanism should act {_HOW.get(d, d)} "
                                f"({par.name} {par.value!r} -> {new!r})",
                     step=_step_size(par.value, new))
            singles.append(e)
            if e.step == 1:
                one_step.append((par, new, e))
    out = list(singles)
    if pairs:
        for (pa, na, ea), (pb, nb, eb) in combinations(one_step, 2):
            if pa.name == pb.name:
                continue
            tag = f"{ea.tag}+{eb.tag}"
            edits = _merge([[_line_edit(pa.line, pa.value, na)], [_line_edit(pb.line, pb.value, nb)],
                            _probe_edits(h, pa, na, tag), _probe_edits(h, pb, nb, tag)])
            out.append(Edit(name=f"{ea.name}+{eb.name}", mechanism=f"{pa.mechanism}+{pb.mechanism}", tag=tag,
                            changes=ea.changes + eb.changes, direction=ea.direction + eb.direction, edits=edits,
                            predicted_effect=f"{ea.predicted_effect}; {eb.predicted_effect}",
                            hypothesis=f"{ea.hypothesis}, and {eb.hypothesis}", step=2))
    return out
