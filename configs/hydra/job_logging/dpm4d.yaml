# Logging of train.py / eval.py (hydra's job_logging, a logging.config.dictConfig; selected
# in configs/train.yaml and configs/eval.yaml): the library's messages (one logger per module,
# dpm4d_torch.*) as plain lines on the console, and with time, module and level in hydra's
# ${hydra.runtime.output_dir}/<app>.log. `hydra.verbose=dpm4d_torch` adds the DEBUG messages
# (e.g. those of train.verbose=false).
version: 1
formatters:
  plain:
    format: "%(message)s"
  detailed:
    format: "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"
handlers:
  console:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stdout
  file:
    class: logging.FileHandler
    formatter: detailed
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
