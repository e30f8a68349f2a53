"""fetchbench's tasks: episodes, grasping, metrics, recordings and the ``fetchbench`` CLI.

Imports point down: ``fetch_tasks`` -> ``perception`` -> ``sim``.
"""
