"""The navigation world: the Unitree Go2 (or its trunk) in procedural indoor layouts, navila-lh."""
