"""The ``websynth`` command line: one entry point for services, worker, jobs, collection and the demo."""
