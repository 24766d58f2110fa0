"""Evaluation: a policy acting in a real browser on benchmark suites, scored by the tasks' own verdicts.

``task`` is the interface a benchmark implements (suites, tasks, verdicts); ``loop`` runs one
episode; ``suites`` holds the registry and the MiniWoB++ and example-site suites; ``metrics``
computes success rates with Wilson intervals and Pass@k; ``store`` keeps runs and episodes in the
database; ``runner`` and ``worker`` run a whole evaluation in process or over Celery.
"""
