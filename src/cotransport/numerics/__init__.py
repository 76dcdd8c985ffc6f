"""The numerical core of the paper: kinematics, the DARE, Algorithm 1, closed
loops, the human's disturbance and the LSTM predictor. No I/O."""
