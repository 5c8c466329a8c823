"""``pilotsim diagnose``: find where a model and measured data disagree, name the missing effect,
add it, and show the gap shrink.

Each step fits the current model, measures the discrepancy (:mod:`pilotsim.diagnose.discrepancy`),
and tests every candidate effect along its signatures (:mod:`pilotsim.diagnose.signature`): score
tests whose null distribution allows for the remnant's colour, for the closed loop (the directions
are computed from the fitted model's remnant-free loop, so they do not carry the remnant that the
measured e and x do), for parameters that exist only with the effect (a supremum over probes,
calibrated by simulation of the joint Gaussian null) and for the number of candidates (min-p
adjustment). Only the effects the experiment allows are candidates (``Effect.requires`` against
:class:`pilotsim.records.Experiment`); a plugin effect that fails in any call (``unsuitable``,
``extend``, its probes, its refit) is dropped and listed as skipped. Every candidate is then refitted as an extended model, its added parameters
searched over their whole range within physical bounds (:func:`pilotsim.diagnose.refit.refit`).
When the smallest adjusted p is below ``alpha`` the model misses something, and among the
converged refits that fit at least as well as the model they extend the one with the largest
positive BIC improvement (LR - k log N, LR = N log(J_base / J_extended)) is added. When it is not,
a refit that removes at least ``LARGE_GAIN`` of the residual power is still added if its
likelihood ratio is significant against its own joint null under the fitted base model
(:class:`pilotsim.diagnose.signature.LRNull`): a badly wrong base model costs the score test its
power where the missing effect is largest. An effect that generalises another (``gain_adaptation``
a ``gain_drift``) is named over it only where its likelihood ratio beyond the other's refit is
significant (:func:`pilotsim.diagnose.signature.beyond_test`). The loop repeats until nothing is
named or ``max_steps`` is reached.

The modules: ``workflow`` (the step loop: :func:`diagnose`, :func:`diagnose_file`,
:func:`candidate_effects`), ``refit`` (the fits), ``discrepancy`` (the measures),
``signature`` (the calibrated tests) and ``result`` (the records). The figures are in
:mod:`pilotsim.plot.diagnosis`, the HTML page in :mod:`pilotsim.report.diagnosis`.
"""

from pilotsim.facade import callable_module
from pilotsim.diagnose.discrepancy import Discrepancy
from pilotsim.diagnose.refit import FitSetup, ModelFit, RefitScore, effect_starts, fit_base, refit_score
from pilotsim.diagnose.result import Candidate, Diagnosis, Excluded, Skipped, Step
from pilotsim.diagnose.signature import ScoreTest, ScoreTests
from pilotsim.diagnose.workflow import (LARGE_GAIN, CandidateChoice, candidate_effects, choose, diagnose,
                                        diagnose_file, refit_note)

__all__ = ["LARGE_GAIN", "Candidate", "CandidateChoice", "Diagnosis", "Discrepancy", "Excluded", "FitSetup",
           "ModelFit", "RefitScore", "ScoreTest", "ScoreTests", "Skipped", "Step", "candidate_effects", "choose",
           "diagnose", "diagnose_file", "effect_starts", "fit_base", "refit_note", "refit_score"]

callable_module(__name__, diagnose)  # ps.diagnose(...) even once this package is bound to the name
