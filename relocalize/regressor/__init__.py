"""The learned pose regressor: datasets, backbones, five uncertainty heads, training, calibration,
prediction and evaluation. The only part of the project that imports torch, torchvision and gpytorch.

Layered, each layer importing only its own and those below (docs/regressor.md, "Modules"): the networks
(config, backbones, heads, losses, ensemble, and the numerics beside them), checkpoints, prediction, and
the workflows. The public entry points are :func:`relocalize.regressor.train.train_model`,
:func:`relocalize.regressor.predict.predict_session`, :func:`relocalize.regressor.evaluate.evaluate_model`,
:func:`relocalize.regressor.calibrate_model.recalibrate` and
:func:`relocalize.regressor.ensemble_build.build_ensemble`. Importing this package imports nothing heavy;
the submodules do.
"""
