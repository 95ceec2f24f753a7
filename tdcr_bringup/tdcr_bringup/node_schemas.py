"""Parameter schemas of the recorder and visualizer nodes (tdcr_core.parameters);
config/recorder.yaml and config/visualizer.yaml hold the same values (a test checks them)."""

from tdcr_core import bags
from tdcr_core.parameters import Param

DEFAULT_MIN_FREE_SPACE = 64 * 2**20  # [bytes] room to finish the bag: the open chunk, summary, metadata

RECORDER = {
    "output_dir": Param("bags", "the bag is created as <output_dir>/<bag_name>"),
    "bag_name": Param("", "bag directory name (empty: tdcr_<date>_<time>)"),
    "storage": Param("mcap", "rosbag2 storage", choices=tuple(bags.STORAGES)),
    "compress": Param(True, "zstd compression"),
    "tags": Param("", "the episode's tags: YAML text or the path of a YAML file"),
    "topics": Param(list(bags.TOPICS), "topics recorded, relative to the node's namespace", choices=bags.TOPICS),
    "min_free_space": Param(DEFAULT_MIN_FREE_SPACE, "[bytes] that must stay free on the output's file system "
                            "(0: no check)", low=0),
}

VISUALIZER = {
    "rate": Param(5.0, "[Hz] of every visualization topic", low=0.0, high=100.0, low_open=True),
    "trace_points": Param(500, "tip and reference traces keep this many points", low=1, high=1_000_000),
    "backbone_timeout": Param(0.5, "[s] without a driver backbone message the PCC shape is drawn", low=0.0,
                              high=10.0, low_open=True),
}
