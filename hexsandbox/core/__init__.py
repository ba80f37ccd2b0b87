"""The core: the robot's geometry and kinematics (``robot``), the map format (``maps``), the
observation and action layout (``obs``), and the safe file formats and paths everything shares
(``checkpoint``, ``paths``, ``provenance``). It imports nothing else of hexsandbox."""
