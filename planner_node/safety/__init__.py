"""What makes a plan safe: which samples may be executed (``validity``), the vehicles not planned as
obstacles (``obstacles``), the fallback walk and the final verification (``fallback``, with the
car-following of ``yielding``; compiled in ``follow_kernels`` and ``walk_kernel``)."""
