"""ddhrl: deep decoupled hierarchical RL for a robotic sketching agent."""
