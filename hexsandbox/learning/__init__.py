"""Training: the HLC's typed configuration (``config``), its learner (``ddpg``: DDPG and TD3 on
one code path), replay memory, teacher demonstrations and the training loop (``train``); and the
LLC's supervised training (``llc_train``)."""
