"""Benchmark procedures: each measures one stage on data and returns the figures it found.

One module per benchmark, each with one entry point that ``posetrellis bench ...`` calls
(:mod:`services.cli.bench`) and that returns a :class:`~services.bench.report.BenchReport` (the lines
it prints and the document ``--json`` writes):

* :func:`services.bench.render.bench_render`: model rendering speed;
* :func:`services.bench.preprocess.bench_preprocess`: people found, root error, mask IoU, speed;
* :func:`services.bench.hypotheses.bench_hypotheses`: candidate recall, errors, work and speed;
* :func:`services.bench.verify.bench_verify`: single-frame errors after verification, its speed;
* :func:`services.bench.scale.bench_scale`: job throughput with several worker processes;
* :func:`services.bench.trellis.bench_trellis`: List Viterbi milliseconds per frame.

:mod:`services.bench.scenes` renders model scenes with ideal pre-processing, for tests and benchmarks.
Frames are walked with :func:`services.pipeline.frames.sequence_frames` and detections are matched to
the ground truth with :func:`services.pipeline.evaluate.match_people`, as everywhere else.
"""
