"""Franka Panda table-top world and its long-horizon manipulation suites (arena-lh-l1/l2)."""
