"""The learned pose regressor: datasets, backbones, five uncertainty heads, training, calibration,
prediction and evaluation. The only part of the project that imports torch, torchvision and gpytorch.

The public entry points are :func:`relocalize.regressor.train.train_model`,
:func:`relocalize.regressor.predict.predict_session`, :func:`relocalize.regressor.predict.predict_images`
and :func:`relocalize.regressor.evaluate.evaluate_model`. Importing this package imports nothing heavy;
the submodules do.
"""
