"""Benchmark measurements of the core and the SIL graph (``servo-sil bench``).

Every ``measure_*`` function runs one part of the benchmark and returns plain data: a dict of
*figures* (:class:`~servo_sil.bench.figures.Figure`), each ``{"label", "unit", "value",
"repetitions", "min", "median", "max", "target", "meets"}`` (``value`` is the median where a
figure is repeated; ``min``/``max`` are None for a single measurement; ``target``/``meets`` are
None where the project sets no target). The graph measurements also return the runs they made
(statistics, bag, loss accounting) so that the recorder figures can be computed over all of them.
:func:`run_benchmark` runs everything in one go on one machine and :func:`markdown_report`
formats the result.

What is measured and how:

- offline core: :func:`servo_sim.simulation.simulate` at Ts = h = 1e-5 s for 2 s (one scalar run,
  controller included) and :func:`servo_sim.plant.advance` alone over the same number of RK4
  sub-steps;
- sweep: :func:`servo_sim.sweep.run_sweep` of every registered controller over N plants x 2 s at
  Ts = 1 ms (the elapsed time of each controller's vectorised run, and the whole call);
- sweep_large, tune: ``servo-sil sweep --samples 100000`` and ``servo-sil tune --controller dsmc``
  (1,000 plants) as subprocesses: wall time and peak resident memory (``wait4``);
- floors: the bare round trip of one JointState out and back (:mod:`servo_sil.bench.pingpong`, a
  WaitSet and take as in the graph), between two processes and between two nodes of one process,
  as message objects and as raw CDR bytes; each layout's figures are printed beside the floor of
  its own transport (``LAYOUT_FLOOR``), with the ratio graph step / bare round trip;
- lockstep, per layout (``--layout``): real-time factor, wall and CPU time per step, recording on
  and the composed layout with the recorder in its process (repeated), recording off (once);
  interleaved;
- real time, per layout, idle and with every core loaded by CPU-bound processes started and
  stopped here: every law on both parameter sets idle, on the nominal set loaded
  (``--quality-repeat`` runs each): samples published and in the bag vs ``duration / Ts``,
  publish lateness, commands applied before the next tick (in every run), command latency, and
  the control quality: max |e1| after 0.5 s against the lockstep figure of the same law and case
  (the offline run, equal to lockstep bit for bit);
- recorder: bag messages / wall s of the lockstep runs; messages lost = published (counted by
  every node) - recorded, per topic, over every recorded run;
- replay: the player's publish time minus the bag schedule, and the same stream as received by a
  recorder subscribed to every topic;
- startup: ``python -m servo_sil run`` as a subprocess, from its start to the simulator's first
  step (``first_step_wall_time`` of its statistics) and to its exit with status 0.

The package by concern: :mod:`~servo_sil.bench.options` (what to measure, the error),
:mod:`~servo_sil.bench.figures` (the figure record and the report), :mod:`~servo_sil.bench.machine`,
:mod:`~servo_sil.bench.harness` (graph runs, subprocesses, bag accounting), one module per suite
(``offline``, ``round_trip``, ``lockstep``, ``realtime``, ``recorder``, ``replay``, ``startup``)
and :mod:`~servo_sil.bench.runner` (everything in one go).
"""

from __future__ import annotations

from servo_sil.bench.figures import (
    Figure,
    Figures,
    figure,
    figure_rows,
    json_ready,
    markdown_report,
    section_of,
)
from servo_sil.bench.harness import graph_run, loss_accounting
from servo_sil.bench.machine import machine_info
from servo_sil.bench.options import BenchError, BenchOptions, command_line
from servo_sil.bench.realtime import ON_TIME_TARGET
from servo_sil.bench.runner import BenchStoppedError, run_benchmark

__all__ = [
    "ON_TIME_TARGET",
    "BenchError",
    "BenchOptions",
    "BenchStoppedError",
    "Figure",
    "Figures",
    "command_line",
    "figure",
    "figure_rows",
    "graph_run",
    "json_ready",
    "loss_accounting",
    "machine_info",
    "markdown_report",
    "run_benchmark",
    "section_of",
]
