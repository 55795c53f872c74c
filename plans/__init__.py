"""plans: robot model, collision world, motion planning and inspection primitives."""
