"""The bench's episode function with ``TeacherPolicy.hold_open`` on: how the hold-open records
here were made (``--episode-fn hold_open_episode:run_episode`` with this folder on PYTHONPATH)."""

from devigrasp import episode


def run_episode(spec):
    make = episode.make_policy

    def make_holding(name, checkpoint=None):
        policy = make(name, checkpoint)
        policy.hold_open = True
        return policy

    episode.make_policy = make_holding
    try:
        return episode.run_episode(spec)
    finally:
        episode.make_policy = make
