"""The learner: pi_phi (primitive types) and pi_theta (grasp offset and parameters), BC and REINFORCE."""
