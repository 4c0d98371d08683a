fn main() {
    println!("sure: command line not built yet");
}
