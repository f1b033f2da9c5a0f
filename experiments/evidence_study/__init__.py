"""The evidence study: is the posterior model probability calibrated, and what can the data tell?

``python -m experiments.evidence_study calibration`` — **calibration by simulation**. For each
pair of competing models on a tiny world, data sets are simulated from each model's prior
predictive (a policy drawn from the model's prior, then trajectories), and the posterior
probability ``P(model 0 | y)`` (exact evidence, equal model priors) is binned against the
observed frequency of model 0. If the evidence is right, the reliability diagram lies on the
diagonal up to binomial noise; the plug-in answers it replaces (``p(g | pi_hat)``, BIC) are
scored the same way.

``python -m experiments.evidence_study tell`` — **what can the data tell?** Log Bayes factors
for the truth (mean ± standard error over seeds) against the number of trajectories N: goal
identification, deterministic against stochastic, prior families (Potts against Uniform),
observation noise.

Both run their tasks through :mod:`experiments.runner` (``--workers``, ``--address`` for Ray),
cached per task under ``build/evidence_study/`` (``--resume`` keeps it); the summaries go to
``experiments/results/evidence-{calibration,tell}.{json,md}`` (committed), the plots to
``.png`` beside them (not committed).
"""
