"""The deformable executor: sampling MPC (MPPI, iCEM) over batched spring-mass rollouts of a
planning model, with the correspondence cost to the flow (``DeformableExecutor``); the twin's
particle state from the sensors' point clouds (``state_estimate.CloudStateEstimator``)."""
