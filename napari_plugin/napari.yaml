name: tvflow
display_name: tvflow
contributions:
  commands:
    - id: tvflow.loop_widget
      python_name: tvflow.napari:LoopWidget
      title: tvflow closed loop
  widgets:
    - command: tvflow.loop_widget
      display_name: tvflow closed loop
