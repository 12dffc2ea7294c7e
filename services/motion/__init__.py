"""Human motion: motion-capture readers (BVH, ASF/AMC), retargeting to the 13-DOF model, procedural motion."""
