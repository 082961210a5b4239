"""``polarstream export``: the shipped float16 weights made from a training checkpoint, and
their record (how they were trained and what they score)."""
