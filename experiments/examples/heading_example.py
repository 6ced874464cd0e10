"""A goal predictor of your own, plugged into a config by import path (no change to jaxtele).

``[predictor] builder = "heading_example:make_predictor"`` in a config whose folder holds this file
(or any importable ``package.module:function``) makes every trial of ``jaxtele run`` / ``sweep`` /
``tune`` predict with it; ``[predictor] params = {kappa = 10.0}`` adds the traced parameter
``predictor.kappa`` (sweepable and tunable). See ``byo_run.py`` for the whole round trip.

The rule: the heading baseline of the predictor benchmark (``jaxtele.methods.predictors.heading_predictor``):
softmax over goals of kappa times the cosine between the last 5 steps' displacement and
the direction to each goal. Any ``jaxtele.methods.predictors.Predictor(init, update)`` works the same way:
``update(state, position (D,)) -> (state, Belief)``.
"""

from jaxtele.methods import predictors


def make_predictor(loop, sample, values, soft):
    """The loop builder (``jaxtele.sim.trial.Loop.make_predictor``): the trial's scene (its goals
    (G, 3)), the traced parameters by name, soft None in hard trials."""
    return predictors.heading_predictor(sample.goals, kappa=values["predictor.kappa"], window=5)
