"""Jobs: submitting sequences, the Celery task graph's stage runners, recovery of lost work.

Used by the CLI, the API and the workers; the tasks in ``workers/`` are thin wrappers around
:mod:`services.jobs.runners`, and everyone else enqueues them by name (:mod:`services.jobs.queue`).
"""
