from mtiso.cli.main import main

main()
