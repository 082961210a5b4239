"""The devkit evaluators by name, in the order they run (devkit-free: the command line offers them)."""

TASKS = ('detection', 'lidarseg', 'panoptic')
