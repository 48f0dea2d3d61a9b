"""The deformable executor: sampling MPC (MPPI, iCEM) over batched spring-mass rollouts of a
planning model, with the correspondence cost to the flow (``DeformableExecutor``)."""
