"""tracking: the tracer's 3-D path from cone-beam X-ray recordings of a tumbler."""
