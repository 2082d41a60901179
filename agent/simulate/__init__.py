"""Realistic wheel-loader logs with ground truth, for development and evaluation.

    script (operator actions: scenario.py, script.py, activities.py) -> physics
    (machine.py) -> sensors -> log

Nothing here is used by the identifier; it only proves it.
"""
