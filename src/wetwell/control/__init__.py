"""Controllers behind one protocol: today's rules, PPO, the perfect-information optimum."""
