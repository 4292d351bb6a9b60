"""pemj: intrinsic motivation grounded on multi-level prediction-error dynamics.

A re-implementation of Schillaci, Ciria & Lara, "Tracking Emotions: Intrinsic Motivation
Grounded on Multi-Level Prediction Error Dynamics" (ICDL-EpiRob 2020), in which the
authors' dataset look-up simulator is replaced by a MuJoCo gantry with a top-down camera.
"""

__version__ = "0.1.0"
