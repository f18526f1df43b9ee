"""imuarray.datasets — boards, array logs, the simulator and file I/O.

Everything here speaks SI and the board frame; nanoseconds, degrees and raw
sensor counts exist only inside the file readers and writers.
"""

from imuarray.datasets.board import Board, mimu4444
from imuarray.datasets.csv_io import read_csv, write_csv
from imuarray.datasets.estimates_io import write_estimates_csv, write_estimates_mcap
from imuarray.datasets.log import ArrayLog, Sample, Truth
from imuarray.datasets.mcap_io import iter_mcap, read_mcap, write_mcap
from imuarray.datasets.mimu4444_bin import load_mimu4444
from imuarray.datasets.recording import open_recording, recording_kind
from imuarray.datasets.ros2_io import read_ros2_mcap, write_ros2_mcap
from imuarray.datasets.segment import Segmentation, segment_static
from imuarray.datasets.simulator import simulate

__all__ = ["Board", "mimu4444", "ArrayLog", "Truth", "Sample", "simulate",
           "segment_static", "Segmentation", "write_mcap", "read_mcap", "iter_mcap",
           "read_ros2_mcap", "write_ros2_mcap", "load_mimu4444", "open_recording",
           "recording_kind", "write_estimates_csv", "write_estimates_mcap", "read_csv",
           "write_csv"]
