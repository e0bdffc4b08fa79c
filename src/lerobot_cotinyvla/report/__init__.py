"""`cotinyvla report`: lerobot-eval runs read back as success tables, margins, paired tests, axes and charts."""
