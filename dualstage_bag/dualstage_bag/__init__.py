"""rosbag2-format MCAP recording: writer, reader, message definitions, QoS, recorder, replay."""
