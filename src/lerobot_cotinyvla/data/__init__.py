"""Data tools: the scripted expert and its recordings, PLAN/THINK annotation and teachers, paraphrases, CoT columns."""
