"""What every network of scenemotion shares: the CVAE's reparameterisation and KL term (`cvae`), and the
seeded minibatch Adam loop they train with (`fit`). Imports torch and numpy only."""
