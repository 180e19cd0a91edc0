"""ehra_ros: electro-hydraulic rotary actuator rig emulator with NUIO-based fault-tolerant control."""
