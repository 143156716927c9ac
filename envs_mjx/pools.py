"""A fixed, seeded order for an adaptation pool in which every prefix is a balanced sample.

Racing scores candidates on growing prefixes of the ``adapt`` split, so the split is stored in an
order where the first n instances hold each family in its share of the pool (within one instance)
and, inside a family, each group (a layout) within one instance of the others. A plain shuffle gives
neither: its first 20 can miss a family.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


def balanced_order(items: list[tuple[str, str, str]], seed) -> list[str]:
    """Ids of ``items`` ((id, family, group) triples) in a seeded order whose every prefix is
    balanced across families (in proportion to their sizes) and, within a family, across groups."""
    rng = np.random.default_rng(seed)
    by_family: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for iid, family, group in items:
        by_family[family][group].append(iid)
    queues = {}
    for family in sorted(by_family):
        groups = [list(rng.permutation(sorted(ids))) for _, ids in sorted(by_family[family].items())]
        groups = [groups[k] for k in rng.permutation(len(groups))]
        seq, depth = [], 0
        while any(depth < len(g) for g in groups):  # round-robin over the family's groups
            seq += [str(g[depth]) for g in groups if depth < len(g)]
            depth += 1
        queues[family] = seq
    n = len(items)
    share = {f: len(q) / n for f, q in queues.items()}
    taken = dict.fromkeys(queues, 0)
    order = []
    for step in range(1, n + 1):  # the family furthest behind its share goes next; ties at random
        open_ = [f for f in queues if taken[f] < len(queues[f])]
        tie = rng.permutation(len(open_))
        f = max(zip(open_, tie), key=lambda ft: (step * share[ft[0]] - taken[ft[0]], ft[1]))[0]
        order.append(queues[f][taken[f]])
        taken[f] += 1
    return order


def prefix_imbalance(order: list[str], key: dict[str, str]) -> float:
    """The largest |count of a key's value in a prefix − its share of the whole × prefix length|."""
    total = defaultdict(int)
    for iid in order:
        total[key[iid]] += 1
    seen, worst = defaultdict(int), 0.0
    for n, iid in enumerate(order, 1):
        seen[key[iid]] += 1
        worst = max(worst, max(abs(seen[v] - n * t / len(order)) for v, t in total.items()))
    return worst
