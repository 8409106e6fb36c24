version: 1
robot: {footprint_width: 0.4, footprint_length: 0.8, base_height: 0.0}
cameras:
  front:
    width: 64
    height: 48
    K: [51.2, 0.0, 31.5, 0.0, 51.2, 23.5, 0.0, 0.0, 1.0]
    T_base_camera: [0.3, 0.0, 0.6, 0.5792279653395691, -0.5792279653395691, 0.40557978767263886,
      -0.40557978767263886]
    use_for_training: true
    weight: 1
