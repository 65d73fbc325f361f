"""Training the keypoint network and the built-in detector: what ``scripts/train.py``
(:func:`dkpmv.training.keypoints.train`) and ``scripts/train_detector.py``
(:func:`dkpmv.training.detector.train_detector`) call.

The package imports nothing itself: ``dkpmv.training.config`` or ``.schedule`` load
without the detector code.

Modules, one job each:

- :mod:`~dkpmv.training.config`: the typed configs (``TrainerConfig``, ``DataConfig``,
  ``TrainConfig`` = the schema of configs/train.yaml);
- :mod:`~dkpmv.training.schedule`: warm-up + cosine LR, the time-budget schedule, the
  resumable (DDP-sharded) batch sampler;
- :mod:`~dkpmv.training.state`: RNG states, atomic checkpoints, resume, the run folder;
- :mod:`~dkpmv.training.distributed`: DDP set-up / teardown and collectives;
- :mod:`~dkpmv.training.data`: the object's synthetic training set and its scene split;
- :mod:`~dkpmv.training.loop`: the ``Trainer`` both networks share and ``TrainResult``;
- :mod:`~dkpmv.training.metrics`: keypoint validation metrics;
- :mod:`~dkpmv.training.keypoints`: KeypointNet-SAT training (``train``);
- :mod:`~dkpmv.training.detector_config`, ``detector_samples``, ``detector_eval``,
  :mod:`~dkpmv.training.detector`: CenterNet training (``train_detector``).
"""
