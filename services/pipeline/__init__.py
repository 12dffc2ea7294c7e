"""The estimation pipeline as pure functions: stage 1 per chunk of frames, stage 2 in frame order.

The job system (services.jobs, workers/) calls exactly these functions, as does
:func:`services.pipeline.run.run_direct` (no queue), so both give the same result.
"""
