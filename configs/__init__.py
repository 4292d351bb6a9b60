"""The paper's experiment configs and the small ones, shipped as package data (``pemj.configs``).

The folder lives at the top of the repository as ``configs/`` and is installed as the package
``pemj.configs``, so that ``pemj.make_config("exp4")`` and ``pemj run --config exp4`` find them by name
outside a checkout too (:func:`pemj.common.config.resolve_config_file`).
"""
