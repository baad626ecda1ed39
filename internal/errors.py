"""The one exception type for problems in user input (files, poses, images, configs, flags).

Entry points catch `FilteredNerfError` and print its message as one line, exiting non-zero;
anything else is a bug and keeps its traceback.
"""


class FilteredNerfError(Exception):
  """Bad user input. The message names the file, field or flag and what is wrong with it."""
