"""The table-top world: the Franka Panda with fruit, blocks, containers and a cabinet, arena-lh-l1/l2."""
