"""The ROS 2 adapter: message builders (`messages`), the parameter table (`parameters`), frame
statistics and /diagnostics (`diagnostics`), the `LabclNode` (`node`) and its managed form
(`lifecycle_node`), a background executor (`spinning`) and the Fast DDS profile (`fastdds`)."""
