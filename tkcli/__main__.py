from tkcli.cli.main import main

main()
