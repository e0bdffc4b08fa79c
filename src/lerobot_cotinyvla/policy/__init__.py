"""The LeRobot policy (configuration, modelling, processor), its network, token stream and training stream."""
