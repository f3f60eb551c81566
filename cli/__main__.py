from tvflow._cli import main

if __name__ == "__main__":  # `python -m tvflow`; importing this module (the API docs) runs nothing
    raise SystemExit(main())
