"""MuJoCo MJX worlds and the controllers that run inside them: push world, end-effectors, impedance tasks, filters."""
