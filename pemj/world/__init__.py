"""The world the robot acts in, and what its camera sees: the MJCF scene files (``assets``), the GL backend
(``gl``), the camera and the desk's textures (``camera``, ``textures``, ``view``), the MuJoCo bodies (``sim``),
the authors' look-up simulator (``lookup``), the visuo-motor dataset (``dataset``), the outcome test goals of
the competence measure (``outcome_goals``) and the Gymnasium environments (``gym_env``). Knows nothing of torch
or of the learners.

May import: common. (tests/test_layers.py checks it.)
"""
