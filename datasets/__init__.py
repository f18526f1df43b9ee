"""imuarray.datasets — boards, array logs, the simulator and file I/O."""
