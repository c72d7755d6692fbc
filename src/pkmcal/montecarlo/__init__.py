"""Monte-Carlo accuracy studies: many simulated calibrations, on Dask (issue 13, docs/montecarlo.md).

One draw is a robot drawn from the tolerances, measured at a plan with an instrument model (and the optional
effects beyond the model), identified and compensated by each strategy, and judged by its TCP errors on the
drawn robot (:mod:`pkmcal.montecarlo.draw`). The engine (:mod:`pkmcal.montecarlo.engine`) runs batches of
draws on a dask.distributed cluster and writes them chunk by chunk; :mod:`pkmcal.montecarlo.results`
summarises them. The record of one draw is :class:`pkmcal.montecarlo.record.DrawResult`.
"""
